"""Writing a dataset in the 7-Scenes layout: per-frame files (atomic), split files,
camera.json and manifest.json.

Per frame, in seq-XX/: frame-XXXXXX.color.png, .depth.png, .depth.ideal.png,
.material.png, and .pose.txt written last, so that a frame with a pose file is complete.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np

from simloc.format import (
    atomic_write_bytes,
    encode_depth_mm,
    encode_png,
    format_pose,
    frame_stem,
    sequence_dir_name,
)

FRAME_SUFFIXES = ("color.png", "depth.png", "depth.ideal.png", "material.png", "pose.txt")
_OURS = re.compile(r"^(seq-\d+|TrainSplit\.txt|TestSplit\.txt|camera\.json|manifest\.json)$")


def frame_paths(root: Path, seq: int, index: int) -> dict[str, Path]:
    d = Path(root) / sequence_dir_name(seq)
    stem = frame_stem(index)
    return {s: d / f"{stem}.{s}" for s in FRAME_SUFFIXES}


def frame_complete(root: Path, seq: int, index: int, suffixes=FRAME_SUFFIXES) -> bool:
    paths = frame_paths(root, seq, index)
    return all(paths[s].is_file() for s in suffixes)


def write_frame(root: Path, seq: int, index: int, rgb: np.ndarray, depth_m: np.ndarray,
                depth_ideal_m: np.ndarray | None, flags: np.ndarray | None, T_world_cam: np.ndarray) -> None:
    """Write one frame atomically, file by file, the pose file last."""
    paths = frame_paths(root, seq, index)
    atomic_write_bytes(paths["color.png"], encode_png(rgb, rgb=True))
    atomic_write_bytes(paths["depth.png"], encode_png(encode_depth_mm(depth_m), rgb=False))
    if depth_ideal_m is not None:
        atomic_write_bytes(paths["depth.ideal.png"], encode_png(encode_depth_mm(depth_ideal_m), rgb=False))
    if flags is not None:
        atomic_write_bytes(paths["material.png"], encode_png(flags.astype(np.uint8), rgb=False))
    atomic_write_bytes(paths["pose.txt"], format_pose(T_world_cam).encode())


def is_empty_dir(path: Path) -> bool:
    return not path.exists() or (path.is_dir() and not any(path.iterdir()))


def clear_dataset(path: Path) -> None:
    """Remove what a previous run wrote (sequence folders, splits, camera.json, manifest.json)."""
    for entry in Path(path).iterdir():
        if _OURS.match(entry.name):
            if entry.is_dir():
                shutil.rmtree(entry)
            else:
                entry.unlink()
        elif entry.name.startswith(".") and entry.name.endswith(".tmp"):
            entry.unlink()
