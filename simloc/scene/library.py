"""The scene library: the scene files that ship with simloc (the repository's `scenes/` folder,
installed as the package data `simloc.scenes`), and resolving `--scene NAME|PATH` to a scene
spec: shipped scenes by name, scene files and mesh files by path. Unknown names list the
known ones."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from simloc.errors import SimlocError
from simloc.scene.meshes import scene_from_mesh_file
from simloc.scene.spec import SceneSpec, load_scene_file

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")


class UnknownSceneError(SimlocError):
    pass


_CHECKOUT_SCENES = Path(__file__).resolve().parents[2] / "scenes"


def scenes_dir() -> Path:
    """The folder of the shipped scene files (`*.toml`; each file's `name` key names its scene):
    the checkout's `scenes/` when simloc runs from one, else the installed `simloc.scenes`."""
    if _CHECKOUT_SCENES.is_dir():
        return _CHECKOUT_SCENES
    return Path(str(resources.files("simloc.scenes")))


def _index() -> dict[str, tuple[Path, str]]:
    out = {}
    for p in sorted(scenes_dir().glob("*.toml")):
        with open(p, "rb") as f:
            head = tomllib.load(f)
        out[head.get("name", p.stem)] = (p, head.get("description", ""))
    return out


def scene_names() -> list[tuple[str, str]]:
    """(name, description) of every shipped scene."""
    return [(n, d) for n, (_, d) in _index().items()]


def scene_path(name: str) -> Path | None:
    """The scene file of shipped scene `name`, or None."""
    hit = _index().get(name)
    return hit[0] if hit else None


def known_scene_names() -> list[str]:
    return [n for n, _ in scene_names()]


def resolve_scene(name_or_path: str, **mesh_options) -> SceneSpec:
    """A shipped scene name, a `.toml` scene file, or a mesh file (with `simloc.scene.meshes`)."""
    path = scene_path(name_or_path)
    if path is not None:
        return load_scene_file(path)
    p = Path(name_or_path)
    if p.suffix.lower() == ".toml":
        return load_scene_file(p)
    if p.suffix.lower() in MESH_SUFFIXES:
        if not p.is_file():
            raise SimlocError(f"{p}: mesh file not found")
        return scene_from_mesh_file(p, **mesh_options)
    raise UnknownSceneError(
        f"unknown scene {name_or_path!r}; known scenes: {', '.join(known_scene_names())} "
        f"(or give a path to a .toml scene file or a mesh file {'/'.join(s[1:] for s in MESH_SUFFIXES)})"
    )
