"""The scenes that ship with the project, looked up by name.

Every `*.toml` file in this folder is a scene file; its `name` key is the scene's name.
`scene_path(name)` finds the file, `scene_names()` lists them with their descriptions.
"""

from __future__ import annotations

from pathlib import Path

import tomllib

SCENES_DIR = Path(__file__).resolve().parent


def _index() -> dict[str, tuple[Path, str]]:
    out = {}
    for p in sorted(SCENES_DIR.glob("*.toml")):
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
