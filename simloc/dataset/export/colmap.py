"""`--format colmap`: a COLMAP text model with the images beside it, as pycolmap and hloc read it;
and the reader of a COLMAP `images.txt` (for `simloc render --trajectory`).

```
OUT/images/seq-01/frame-000000.color.png     the colour images, as they are in the dataset
OUT/sparse/0/cameras.txt                     one PINHOLE camera: W H fx fy cx cy (the colour camera)
OUT/sparse/0/images.txt                      IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME (world-to-camera)
                                             then X Y POINT3D_ID per sampled pixel
OUT/sparse/0/points3D.txt                    POINT3D_ID X Y Z R G B ERROR TRACK (IMAGE_ID POINT2D_IDX)
OUT/queries_with_intrinsics.txt              the test frames, 'NAME PINHOLE W H fx fy cx cy' (hloc's query list)
```
COLMAP's pixel centres are at (u + 0.5, v + 0.5), as simloc's. points3D.txt holds
`--points-per-frame` pixels per frame (seeded by sequence and frame number) with their exact scene
coordinates and colours, each seen by the one image it came from; 0 leaves it empty.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simloc.dataset.export.base import Exporter, register, write_bytes
from simloc.dataset.export.source import ExportFrame
from simloc.errors import SimlocError
from simloc.format import atomic_write_text
from simloc.geometry import invert_rigid, quaternion_to_rotation, rotation_to_quaternion

MODEL = Path("sparse") / "0"


def image_name(frame: ExportFrame) -> str:
    return f"{frame.ref.name}{frame.color_suffix.replace('.', '.color.', 1)}"


def colmap_pose_line(image_id: int, T_world_cam: np.ndarray, camera_id: int, name: str) -> str:
    """One images.txt line: IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME (world-to-camera)."""
    T = invert_rigid(np.asarray(T_world_cam, np.float64))
    q = rotation_to_quaternion(T[:3, :3])
    return f"{image_id} " + " ".join(f"{v:.12g}" for v in (*q, *T[:3, 3])) + f" {camera_id} {name}"


@register
class ColmapExporter(Exporter):
    name = "colmap"
    summary = "COLMAP text model (sparse/0/cameras.txt, images.txt, points3D.txt) with images/"

    def entries(self, src):
        return ("images", "sparse", "queries_with_intrinsics.txt")

    def done_path(self, out, src, frame):
        return out / "images" / image_name(frame)

    def frame_record(self, src, frame):
        """(K, 2) pixel positions, (K, 3) world points, (K, 3) uint8 colours of the sampled pixels."""
        k = int(self.options.get("points_per_frame", 0))
        if k <= 0 or not src.has_depth:
            return None
        depth = src.coords_depth(frame)
        h, w = depth.shape
        valid = np.flatnonzero(depth.ravel() > 0)
        rng = np.random.default_rng([frame.ref.sequence, frame.ref.index])
        pick = np.sort(rng.choice(valid, size=min(k, len(valid)), replace=False))
        color = src.color(frame)
        if color.shape[:2] != (h, w):
            raise SimlocError(f"{frame.ref.color_path}: colour image is {color.shape[1]}x{color.shape[0]}, "
                              f"expected {w}x{h} (camera.json)")
        v, u = np.divmod(pick, w)
        z = depth[v, u].astype(np.float64)
        c, T = src.rig.color, src.T_world_color(frame)
        X = np.stack([(u + 0.5 - c.cx) / c.fx * z, (v + 0.5 - c.cy) / c.fy * z, z], 1)
        return np.stack([u + 0.5, v + 0.5], 1), X @ T[:3, :3].T + T[:3, 3], color[v, u]

    def write_frame(self, out, src, frame):
        record = self.frame_record(src, frame)
        write_bytes(self.done_path(out, src, frame), src.color_bytes(frame))
        return record

    def finish(self, out, src, records):
        (w, h), c = src.size, src.rig.color
        model = out / MODEL
        model.mkdir(parents=True, exist_ok=True)
        atomic_write_text(model / "cameras.txt", "# Camera list with one line of data per camera:\n"
                          "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
                          f"1 PINHOLE {w} {h} {c.fx:.12g} {c.fy:.12g} {c.cx:.12g} {c.cy:.12g}\n")
        images, points, pid = [], [], 1
        for image_id, (frame, rec) in enumerate(zip(src.frames, records), 1):
            images.append(colmap_pose_line(image_id, src.T_world_color(frame), 1, image_name(frame)))
            obs = []
            if rec is not None:
                for k, (xy, P, rgb) in enumerate(zip(*rec)):
                    obs.append(f"{xy[0]:.6f} {xy[1]:.6f} {pid}")
                    points.append(f"{pid} {P[0]:.9f} {P[1]:.9f} {P[2]:.9f} {rgb[0]} {rgb[1]} {rgb[2]} 0 {image_id} {k}")
                    pid += 1
            images.append(" ".join(obs))
        atomic_write_text(model / "images.txt", "# Image list with two lines of data per image:\n"
                          "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
                          "#   POINTS2D[] as (X, Y, POINT3D_ID)\n" + "\n".join(images) + "\n")
        atomic_write_text(model / "points3D.txt", "# 3D point list with one line of data per point:\n"
                          "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
                          + "".join(p + "\n" for p in points))
        queries = [f"{image_name(f)} PINHOLE {w} {h} {c.fx:.12g} {c.fy:.12g} {c.cx:.12g} {c.cy:.12g}\n"
                   for f in src.frames if f.split == "test"]
        atomic_write_text(out / "queries_with_intrinsics.txt", "".join(queries))
        return {"images": len(src.frames), "points3D": len(points), "model": str(MODEL)}


def read_colmap_images(path: str | Path) -> list[tuple[str, np.ndarray]]:
    """(NAME, T_world_cam (4, 4)) per image of a COLMAP images.txt, sorted by name.

    As COLMAP reads it: comment and blank lines are skipped before an image line, and the line after
    each image line is its POINTS2D line (possibly empty). Raises SimlocError naming the line."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise SimlocError(f"{path}: cannot read images.txt ({e})") from None
    out, n = [], 0
    while n < len(lines):
        line = lines[n].strip()
        n += 1
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        try:
            vals = [float(t) for t in tok[1:8]]
            int(tok[0]), int(tok[8])
        except (ValueError, IndexError):
            raise SimlocError(f"{path}:{n}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', "
                              f"got {line[:80]!r}") from None
        if len(tok) < 10 or not np.all(np.isfinite(vals)) or np.linalg.norm(vals[:4]) < 1e-9:
            raise SimlocError(f"{path}:{n}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME' with a "
                              f"non-zero quaternion, got {line[:80]!r}")
        T_cam_world = np.eye(4)
        T_cam_world[:3, :3] = quaternion_to_rotation(np.asarray(vals[:4]))
        T_cam_world[:3, 3] = vals[4:7]
        out.append((" ".join(tok[9:]), invert_rigid(T_cam_world)))
        n += 1  # the POINTS2D line
    if not out:
        raise SimlocError(f"{path}: no images in images.txt")
    return sorted(out, key=lambda item: item[0])
