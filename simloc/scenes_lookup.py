"""Resolving `--scene NAME|PATH` to a scene spec: shipped scenes by name, scene files and
mesh files by path. Unknown names list the known ones."""

from __future__ import annotations

from pathlib import Path

import scenes
from simloc.errors import SimlocError
from simloc.scenefile import SceneSpec, load_scene_file

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")


class UnknownSceneError(SimlocError):
    pass


def known_scene_names() -> list[str]:
    return [n for n, _ in scenes.scene_names()]


def resolve_scene(name_or_path: str, **mesh_options) -> SceneSpec:
    """A shipped scene name, a `.toml` scene file, or a mesh file (with `simloc.meshes`)."""
    path = scenes.scene_path(name_or_path)
    if path is not None:
        return load_scene_file(path)
    p = Path(name_or_path)
    if p.suffix.lower() == ".toml":
        return load_scene_file(p)
    if p.suffix.lower() in MESH_SUFFIXES:
        if not p.is_file():
            raise SimlocError(f"{p}: mesh file not found")
        from simloc.meshes import scene_from_mesh_file

        return scene_from_mesh_file(p, **mesh_options)
    raise UnknownSceneError(
        f"unknown scene {name_or_path!r}; known scenes: {', '.join(known_scene_names())} "
        f"(or give a path to a .toml scene file or a mesh file {'/'.join(s[1:] for s in MESH_SUFFIXES)})"
    )
