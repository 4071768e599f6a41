"""`--format ace` and `--format dsacstar`: the layout that ACE's and DSAC*'s dataset loaders read
(nianticlabs/ace and vislearn/dsacstar `dataset.py`, as their `datasets/setup_7scenes.py` builds it).

```
OUT/train/  (and OUT/test/)
  rgb/seq-01-frame-000000.color.png          the colour image, as it is in the dataset
  depth/seq-01-frame-000000.depth.png        sensor depth registered to colour, uint16 mm, 0 = invalid
  calibration/seq-01-frame-000000.calibration.txt   the focal length (or the 3x3 K, see below)
  poses/seq-01-frame-000000.pose.txt         4x4 colour camera-to-world
  init/seq-01-frame-000000.dat               scene coordinates at stride 8, torch float32 (3, H/8, W/8)
  eye/seq-01-frame-000000.dat                camera coordinates at stride 8 from the sensor depth (DSAC* RGB-D)
  scene_coords/seq-01-frame-000000.npy       scene coordinates at full resolution, float32 (H, W, 3), NaN invalid
```
The loaders sort each folder by name, so every folder holds one file per frame under the same
name. The calibration is one focal length when fx = fy and the principal point is the image
centre (all these loaders assume); otherwise ACE gets the 3x3 matrix (its loader reads one) and
DSAC*, whose loader cannot, is refused.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simloc.dataset.export.base import Exporter, depth_png_bytes, npy_bytes, register, write_bytes
from simloc.dataset.export.scene_coords import backproject, scene_coords_stride
from simloc.dataset.export.source import ExportFrame, ExportSource
from simloc.dataset.export.torchfile import tensor_file_bytes
from simloc.errors import SimlocError
from simloc.format import format_pose


def centred_focal(src: ExportSource) -> float | None:
    """The colour camera's focal length when fx = fy and (cx, cy) = (W/2, H/2), else None."""
    c, (w, h) = src.rig.color, src.size
    tol = 1e-6 * max(w, h)
    if abs(c.fx - c.fy) <= 1e-9 * c.fx and abs(c.cx - w / 2) <= tol and abs(c.cy - h / 2) <= tol:
        return c.fx
    return None


@register
class AceExporter(Exporter):
    name = "ace"
    needs_depth = True
    summary = "ACE layout: train/ and test/ with rgb, depth, calibration, poses, init (scene coordinates)"

    def entries(self, src):
        return tuple(dict.fromkeys(f.split for f in src.frames))

    def calibration_text(self, src: ExportSource) -> str:
        f = centred_focal(src)
        if f is not None:
            return f"{f:.10g}\n"
        return "".join(" ".join(f"{v:.10g}" for v in row) + "\n" for row in src.rig.color.matrix())

    def done_path(self, out, src, frame):
        return out / frame.split / "poses" / f"{frame.flat_name}.pose.txt"

    def write_frame(self, out: Path, src: ExportSource, frame: ExportFrame):
        d, name, K = out / frame.split, frame.flat_name, src.rig.color
        T = src.T_world_color(frame)
        write_bytes(d / "rgb" / f"{name}.color{frame.color_suffix}", src.color_bytes(frame))
        depth = src.depth(frame)
        write_bytes(d / "depth" / f"{name}.depth.png", depth_png_bytes(depth))
        coords = src.coords_depth(frame, depth)
        write_bytes(d / "scene_coords" / f"{name}.npy", npy_bytes(backproject(coords, K, T)))
        write_bytes(d / "init" / f"{name}.dat", tensor_file_bytes(scene_coords_stride(coords, K, T)))
        write_bytes(d / "eye" / f"{name}.dat", tensor_file_bytes(scene_coords_stride(depth, K, np.eye(4))))
        write_bytes(d / "calibration" / f"{name}.calibration.txt", self.calibration_text(src).encode())
        write_bytes(self.done_path(out, src, frame), format_pose(T).encode())

    def finish(self, out, src, records):
        return {"calibration": "focal" if centred_focal(src) is not None else "K"}


@register
class DsacStarExporter(AceExporter):
    name = "dsacstar"
    summary = "DSAC* layout (the same as ace; the calibration is always one focal length)"

    def check(self, src):
        if centred_focal(src) is None:
            c, (w, h) = src.rig.color, src.size
            raise SimlocError(f"{src.root}/camera.json: --format dsacstar needs fx = fy and the principal point at "
                              f"the image centre ({w / 2}, {h / 2}) (DSAC*'s loader reads one focal length); the "
                              f"colour camera has fx {c.fx}, fy {c.fy}, c ({c.cx}, {c.cy}); use --format ace, whose "
                              f"loader reads a 3x3 matrix")
