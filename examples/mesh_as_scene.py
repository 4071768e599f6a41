"""Render your own mesh as a scene: writes a small vertex-coloured "scan" of a room (a PLY made with
trimesh), previews it, renders 60 frames in the 7-Scenes layout, then replays one of the rendered
sequences through the same mesh.

    .venv/bin/python examples/mesh_as_scene.py [OUT_DIR]     (default: data/example-mesh)
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import trimesh


def make_scan(path: Path) -> None:
    """A 4 x 3.5 x 2.5 m room shell (faces inward) with a few coloured boxes, as one PLY."""
    rng = np.random.default_rng(0)
    room = trimesh.creation.box(extents=[4.0, 3.5, 2.5])
    room.apply_translation([2.0, 1.75, 1.25])
    room.invert()
    room = room.subdivide().subdivide()
    room.visual.vertex_colors = np.c_[rng.integers(120, 220, (len(room.vertices), 3)), np.full(len(room.vertices), 255)]
    parts = [room]
    for center, size in [((0.5, 0.5, 0.4), (0.8, 0.6, 0.8)), ((3.4, 2.9, 0.5), (0.9, 0.8, 1.0)),
                         ((2.0, 3.2, 0.9), (1.6, 0.4, 1.8)), ((3.5, 0.6, 0.3), (0.6, 0.6, 0.6))]:
        b = trimesh.creation.box(extents=size)
        b.apply_translation(center)
        b.visual.face_colors = np.c_[rng.integers(30, 255, (len(b.faces), 3)), np.full(len(b.faces), 255)]
        parts.append(b)
    trimesh.util.concatenate(parts).export(path)


def simloc(*args) -> None:
    print("$ simloc", " ".join(map(str, args)))
    subprocess.run([sys.executable, "-m", "simloc", *map(str, args)], check=True)


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "data/example-mesh")
    out.mkdir(parents=True, exist_ok=True)
    scan = out / "scan.ply"
    make_scan(scan)
    simloc("preview", "--scene", scan, "--out", out / "preview.png", "--views", 4)
    simloc("render", "--scene", scan, "--frames", 60, "--sequences", 3, "--test-sequences", 1,
           "--width", 320, "--height", 240, "--out", out / "dataset", "--force", "--no-progress")
    simloc("render", "--scene", scan, "--trajectory", out / "dataset" / "seq-02", "--width", 320, "--height", 240,
           "--out", out / "replay", "--force", "--no-progress")


if __name__ == "__main__":
    main()
