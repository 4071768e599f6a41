"""A scene's size checked against the free-space grid before the grid is allocated: a mesh in
millimetres read as metres is a box kilometres wide, whose 5 cm occupancy grid would need TiB.
"""

from __future__ import annotations

import numpy as np

from simloc.errors import SimlocError

MAX_GRID_VOXELS = 60_000_000  # ~1.5 GB of working memory for the clearance transform
GRID_PITCH = 0.05  # metres, the free-space grid of build_scene


def grid_shape(lo, hi, pitch: float) -> np.ndarray:
    return np.maximum(np.ceil((np.asarray(hi, float) - np.asarray(lo, float)) / pitch), 1)


def check_scene_extent(lo, hi, source: str, pitch: float = GRID_PITCH, pad: float = 0.0) -> None:
    """Raise SimlocError when a scene spanning [lo, hi] (metres; the grid covers `pad` more on each
    side) is too large for a free-space grid of `pitch`, saying how large it is and which --scale
    would turn millimetres or centimetres into metres."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ext = hi - lo
    if not np.all(np.isfinite(ext)):
        raise SimlocError(f"{source}: the scene's coordinates are not finite numbers")
    cells = float(np.prod(grid_shape(lo - pad, hi + pad, pitch)))
    if cells <= MAX_GRID_VOXELS:
        return
    size = " x ".join(f"{e:.4g}" for e in ext)
    side = MAX_GRID_VOXELS ** (1 / 3) * pitch  # a cube this wide fits the grid
    fits = [(f, unit) for f, unit in ((0.001, "millimetres"), (0.01, "centimetres"))
            if 1.0 <= ext.max() * f <= side]
    if fits:
        hint = "; ".join(f"if it is in {unit}, pass --scale {f:g}" for f, unit in fits)
    else:
        hint = f"scale it to metres with --scale (at most about {side:.0f} m wide)"
    raise SimlocError(f"{source}: scene is {size} units; {hint} (as metres it is too large for the camera "
                      f"planner's free-space grid)")
