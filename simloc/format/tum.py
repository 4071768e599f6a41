"""TUM RGB-D trajectory files (`groundtruth.txt`, `--poses-out FILE.tum`): one
`timestamp tx ty tz qx qy qz qw` line per pose, camera-to-world, `#` comments; and the timestamps
that simloc gives the frames of a 7-Scenes-layout dataset.

Timestamps: frame `i` of sequence `s` is at `TUM_SEQUENCE_SPACING_S * s + i / fps` seconds, fps
from manifest.json (`fps`, 30 when absent: the real 7-Scenes Kinect ran at 30 Hz). Sequences
then never share a timestamp (a sequence would have to last 10000 s, 300 000 frames at 30 Hz),
so one file can hold a whole split and evo associates poses by timestamp alone.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from simloc.format.atomic import atomic_write_text
from simloc.format.errors import DatasetFormatError
from simloc.format.manifest import manifest_or_none
from simloc.geometry import quaternion_to_rotation, rotation_to_quaternion

TUM_SEQUENCE_SPACING_S = 10000.0
DEFAULT_FPS = 30.0
TUM_HEADER = "# timestamp tx ty tz qx qy qz qw"


def dataset_fps(root: str | os.PathLike) -> float:
    """Frame rate of a dataset: manifest.json's `fps`, else 30 (the real 7-Scenes)."""
    m = manifest_or_none(root)
    fps = (m or {}).get("fps", DEFAULT_FPS)
    if not isinstance(fps, int | float) or isinstance(fps, bool) or not np.isfinite(fps) or fps <= 0:
        raise DatasetFormatError(f"{Path(root) / 'manifest.json'}: field 'fps': expected a positive number, "
                                 f"got {fps!r}")
    return float(fps)


def frame_timestamps(sequences, indices, fps: float) -> np.ndarray:
    """(N,) float64 seconds of frames (sequence s, index i): TUM_SEQUENCE_SPACING_S * s + i / fps."""
    s = np.asarray(sequences, np.float64)
    i = np.asarray(indices, np.float64)
    return TUM_SEQUENCE_SPACING_S * s + i / float(fps)


def format_tum(timestamps, T_world_cam) -> str:
    """TUM trajectory text of (N,) timestamps and (N, 4, 4) camera-to-world poses (quaternion w >= 0)."""
    T = np.asarray(T_world_cam, np.float64).reshape(-1, 4, 4)
    ts = np.asarray(timestamps, np.float64).reshape(-1)
    if len(ts) != len(T):
        raise ValueError(f"{len(ts)} timestamps for {len(T)} poses")
    q = rotation_to_quaternion(T[:, :3, :3]).reshape(-1, 4)  # w, x, y, z
    lines = [TUM_HEADER]
    for t, Ti, qi in zip(ts, T, q):
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*Ti[:3, 3], qi[1], qi[2], qi[3], qi[0])))
    return "\n".join(lines) + "\n"


def write_tum(path: str | os.PathLike, timestamps, T_world_cam) -> None:
    """Write a TUM trajectory file atomically (see `format_tum`)."""
    atomic_write_text(path, format_tum(timestamps, T_world_cam))


def parse_tum(text: str, source: str = "<tum>") -> tuple[np.ndarray, np.ndarray]:
    """(timestamps (N,), T_world_cam (N, 4, 4)) of TUM trajectory text; DatasetFormatError names the line."""
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            vals = [float(t) for t in line.replace(",", " ").split()]
        except ValueError:
            raise DatasetFormatError(f"{source}:{n}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', "
                                     f"got {line[:80]!r}") from None
        if len(vals) != 8:
            raise DatasetFormatError(f"{source}:{n}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', "
                                     f"got {len(vals)}")
        if not np.all(np.isfinite(vals)) or np.linalg.norm(vals[4:]) < 1e-9:
            raise DatasetFormatError(f"{source}:{n}: expected 8 finite numbers 'timestamp tx ty tz qx qy qz qw' "
                                     f"with a non-zero quaternion, got {line[:80]!r}")
        rows.append(vals)
    if not rows:
        raise DatasetFormatError(f"{source}: no poses in the trajectory file")
    a = np.asarray(rows, np.float64)
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, :3, :3] = quaternion_to_rotation(np.concatenate([a[:, 7:8], a[:, 4:7]], axis=1))
    T[:, :3, 3] = a[:, 1:4]
    return a[:, 0], T
