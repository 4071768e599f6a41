"""Small synthetic 7-Scenes datasets with analytic depth (a box room of six planes), for
tests and quick demos that must not depend on the renderer.

Depth is exact: for a plane n . X = c (world) and the camera ray r = K^-1 (u, v, 1) of a
pixel, z = (c - n . C) / (n . R r) with T_world_cam = [R | C]. Colour is a per-wall tint
times a checkerboard in world coordinates, so images carry pose information.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from simloc.format import (
    CameraRig,
    PinholeIntrinsics,
    atomic_write_text,
    encode_png,
    frame_stem,
    sequence_dir_name,
    write_camera_json,
    write_color_png,
    write_depth_png,
    write_pose,
    write_split,
)
from simloc.geometry import look_at

ROOM = (4.0, 3.0, 2.5)  # x, y, z extent in metres, z up, origin at a floor corner
_TINTS = np.array([[230, 80, 80], [80, 200, 80], [80, 80, 230],
                   [220, 200, 60], [200, 90, 200], [70, 200, 210]], dtype=np.float64)


def box_planes(room=ROOM) -> list[tuple[np.ndarray, float]]:
    """The six walls as (unit normal n, offset c) with n . X = c."""
    sx, sy, sz = room
    out = []
    for axis, size in enumerate((sx, sy, sz)):
        n = np.zeros(3)
        n[axis] = 1.0
        out += [(n.copy(), 0.0), (n.copy(), size)]
    return out


def render_box_frame(T_world_cam: np.ndarray, intr: PinholeIntrinsics, width: int, height: int,
                     room=ROOM) -> tuple[np.ndarray, np.ndarray]:
    """Analytic (colour (H, W, 3) uint8, depth (H, W) float32 metres) of a camera inside the
    box room; OpenCV camera frame."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    R, C = T_world_cam[:3, :3], T_world_cam[:3, 3]
    rw = rays @ R.T
    best = np.full(u.shape, np.inf)
    wall = np.zeros(u.shape, dtype=np.int64)
    for k, (n, c) in enumerate(box_planes(room)):
        denom = rw @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (c - n @ C) / denom
        ok = np.isfinite(z) & (z > 1e-6) & (z < best)
        best[ok] = z[ok]
        wall[ok] = k
    depth = np.where(np.isfinite(best), best, 0.0).astype(np.float32)
    X = C + rw * depth[..., None]
    checker = ((np.floor(X * 2.0).astype(np.int64).sum(-1)) % 2) * 0.45 + 0.55
    color = (_TINTS[wall] * checker[..., None]).clip(0, 255).astype(np.uint8)
    return color, depth


def tour_poses(n: int, rng: np.random.Generator, room=ROOM, jitter: float = 0.15) -> np.ndarray:
    """(n, 4, 4) T_world_cam along one loop around the room centre looking at the far walls,
    perturbed by `jitter` metres (so test sequences revisit the training space, as a regressor needs)."""
    sx, sy, sz = room
    s = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 0.2)
    out = []
    for a in s:
        eye = np.array([sx / 2 + 0.8 * np.cos(a), sy / 2 + 0.6 * np.sin(a), 1.4])
        eye += rng.normal(0, jitter, 3) * np.array([1, 1, 0.3])
        target = np.array([sx / 2 + 3 * np.cos(a + 1.2), sy / 2 + 3 * np.sin(a + 1.2), 1.2])
        out.append(look_at(eye, target + rng.normal(0, 0.1, 3)))
    return np.stack(out)


def seven_scenes_pose_text(T: np.ndarray) -> str:
    """Pose text with the real 7-Scenes quirks: tab-separated with a trailing tab, CRLF,
    3-digit exponents ('9.3817085e-001')."""
    lines = []
    for row in T:
        cells = [re.sub(r"e([+-])(\d\d)$", r"e\g<1>0\2", f"{v:.7e}") for v in row]
        lines.append("\t".join(cells) + "\t\r\n")
    return "".join(lines)


def write_box_dataset(
    root: str | Path,
    train_sequences: int = 2,
    test_sequences: int = 1,
    frames: int = 20,
    width: int = 80,
    height: int = 60,
    seed: int = 0,
    quirks: bool = False,
    write_camera: bool = True,
) -> Path:
    """Write a box-room scene in the 7-Scenes layout. With `quirks`, pose files and split
    files use the real files' format (tabs + trailing tab, CRLF, 3-digit exponents) and
    depth PNGs mark some invalid pixels as 0 and others as 65535."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    f = 585.0 * width / 640.0
    rig = CameraRig(width=width, height=height,
                    depth=PinholeIntrinsics(f, f, 320.0 * width / 640, 240.0 * height / 480),
                    color=PinholeIntrinsics(f, f, 320.0 * width / 640, 240.0 * height / 480))
    if write_camera:
        write_camera_json(root / "camera.json", rig)
    n_seq = train_sequences + test_sequences
    train = list(range(1, train_sequences + 1))
    test = list(range(train_sequences + 1, n_seq + 1))
    if quirks:
        for name, seqs in (("TrainSplit.txt", train), ("TestSplit.txt", test)):
            atomic_write_text(root / name, "".join(f"sequence{s}\r\n" for s in seqs))
    else:
        write_split(root / "TrainSplit.txt", train)
        write_split(root / "TestSplit.txt", test)
    for s in range(1, n_seq + 1):
        d = root / sequence_dir_name(s)
        d.mkdir(exist_ok=True)
        for i, T in enumerate(tour_poses(frames, rng)):
            color, depth = render_box_frame(T, rig.depth, width, height)
            stem = d / frame_stem(i)
            write_color_png(f"{stem}.color.png", color)
            if quirks:
                atomic_write_text(f"{stem}.pose.txt", seven_scenes_pose_text(T))
                mm = np.rint(depth * 1000).astype(np.uint16)
                mm[:, -2:] = 0  # real 7-Scenes: right-most columns are 0
                mm[0, :3] = 65535
                Path(f"{stem}.depth.png").write_bytes(encode_png(mm, rgb=False))
            else:
                write_pose(f"{stem}.pose.txt", T)
                write_depth_png(f"{stem}.depth.png", depth)
    return root
