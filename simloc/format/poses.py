"""Pose files (`frame-XXXXXX.pose.txt`): a 4x4 camera-to-world matrix as text.

Readers accept the quirks of real files: tab-separated with a trailing tab, CRLF line ends,
3-digit exponents (`9.3817085e-001`); other datasets in the same naming use commas or spaces.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from simloc.format.atomic import atomic_write_text
from simloc.format.errors import DatasetFormatError
from simloc.geometry import check_rigid

_SEP = re.compile(r"[,\s]+")


def format_pose(T_world_cam: np.ndarray) -> str:
    """4x4 camera-to-world pose as text: 4 lines, tab-separated with a trailing tab
    (the layout of real 7-Scenes files), LF line ends."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"expected a 4x4 pose, got shape {T.shape}")
    return "".join("".join(f"{v:.10e}\t" for v in row) + "\n" for row in T)


def parse_pose(text: str, source: str = "<pose>", rigid_tol: float = 1e-3) -> np.ndarray:
    """Parse a 4x4 pose from text separated by tabs, commas or spaces (any line ends).

    Raises DatasetFormatError naming `source` when it is not 16 numbers or not rigid.
    """
    tokens = [t for t in _SEP.split(text.strip()) if t]
    try:
        values = [float(t) for t in tokens]
    except ValueError as e:
        raise DatasetFormatError(f"{source}: malformed pose file ({e}); expected 16 numbers") from None
    if len(values) != 16:
        raise DatasetFormatError(
            f"{source}: malformed pose file: expected 16 numbers (a 4x4 matrix), got {len(values)}"
        )
    T = np.array(values, dtype=np.float64).reshape(4, 4)
    try:
        return check_rigid(T, tol=rigid_tol, what=source)
    except ValueError as e:
        raise DatasetFormatError(str(e)) from None


def read_pose(path: str | os.PathLike, rigid_tol: float = 1e-3) -> np.ndarray:
    """Read a 4x4 camera-to-world pose file (see `parse_pose`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise DatasetFormatError(f"{path}: pose file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetFormatError(f"{path}: cannot read pose file ({e})") from None
    return parse_pose(text, source=str(path), rigid_tol=rigid_tol)


def write_pose(path: str | os.PathLike, T_world_cam: np.ndarray) -> None:
    atomic_write_text(path, format_pose(T_world_cam))
