"""simloc scenes: list the shipped scenes."""

from __future__ import annotations

from simloc.scene.library import scene_names

NAME = "scenes"
ORDER = 20
HELP = "list the shipped scenes, one per line: name, then a short description"


def add_arguments(p):
    pass


def run(args) -> int:
    items = scene_names()
    width = max(len(n) for n, _ in items)
    for name, desc in items:
        print(f"{name:<{width}}  {desc}")
    return 0
