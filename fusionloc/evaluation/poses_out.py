"""`--poses-out FILE.tum` of `fusionloc eval` and `fusionloc predict`: estimated poses as a TUM
trajectory, in the conventions of `simloc export --format tum`, so that `evo_ape tum
OUT/groundtruth.txt FILE.tum` scores them against an exported ground truth.

Like the export, the file holds the *colour* camera's poses (T_world_color = T_world_depth @
inv(T_color_depth); the same as the dataset's poses for registered rigs) and frame (sequence s,
index i) is at `10000 s + i / fps` seconds (simloc.format.tum).
"""

from __future__ import annotations

import csv
import os
import re
from pathlib import Path

import numpy as np

from fusionloc.data.poses import tq_to_pose
from fusionloc.errors import ConfigError
from simloc.format import CameraRig, read_rig
from simloc.format.tum import dataset_fps, frame_timestamps, write_tum
from simloc.geometry import invert_rigid

_FRAME = re.compile(r"^frame-(\d+)\.")
_SEQ = re.compile(r"^seq-(\d+)$")


def check_poses_out(path: str | os.PathLike | None) -> Path | None:
    """Refuse a --poses-out that cannot be written (a folder, a missing or read-only parent) before
    any inference; returns the path."""
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"--poses-out {p}: is a folder; expected a file name such as poses.tum")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"--poses-out {p}: folder {parent} not found")
    if not os.access(parent, os.W_OK):
        raise ConfigError(f"--poses-out {p}: folder {parent} is not writable")
    return p


def colour_poses(T_world_depth: np.ndarray, rig: CameraRig) -> np.ndarray:
    """(N, 4, 4) depth-camera poses -> the colour camera's (identity extrinsic: unchanged)."""
    return np.asarray(T_world_depth, np.float64) @ invert_rigid(np.asarray(rig.T_color_depth, np.float64))


def write_poses_tum(path: str | os.PathLike, data_root: str | os.PathLike, sequences, indices,
                    T_world_depth: np.ndarray, rig: CameraRig | None = None) -> None:
    """Write estimated depth-camera poses of frames (sequence, index) of the dataset at `data_root`
    as a TUM file of colour-camera poses with simloc's timestamps."""
    rig = rig or read_rig(data_root)
    ts = frame_timestamps(sequences, indices, dataset_fps(data_root))
    write_tum(path, ts, colour_poses(T_world_depth, rig))


def predictions_poses(csv_path: str | os.PathLike, refined: bool = False) -> tuple[np.ndarray, ...]:
    """(sequence (N,), index (N,), T_world_cam (N, 4, 4)) from an eval's predictions.csv (the
    refined poses when `refined` and the file has them)."""
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    kind = "refined" if refined and rows and "tx_refined" in rows[0] else "pred"
    seq = np.array([int(r["sequence"]) for r in rows])
    idx = np.array([int(r["index"]) for r in rows])
    t = np.array([[float(r[f"t{a}_{kind}"]) for a in "xyz"] for r in rows]).reshape(-1, 3)
    q = np.array([[float(r[f"q{a}_{kind}"]) for a in "wxyz"] for r in rows]).reshape(-1, 4)
    return seq, idx, tq_to_pose(t, q)


def frame_of(color_path: str | os.PathLike) -> tuple[Path, int, int] | None:
    """(dataset folder, sequence, index) of a frame file at DATASET/seq-XX/frame-XXXXXX.*, else None."""
    p = Path(color_path).resolve()
    m, s = _FRAME.match(p.name), _SEQ.match(p.parent.name)
    if not (m and s):
        return None
    return p.parent.parent, int(s.group(1)), int(m.group(1))
