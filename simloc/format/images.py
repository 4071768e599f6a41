"""Depth and colour images: uint16 millimetre depth PNGs (65535 invalid on write; 0 and 65535
invalid on read, as in real 7-Scenes) and 8-bit RGB colour (PNG or JPEG)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from simloc.format import png
from simloc.format.atomic import atomic_write_bytes
from simloc.format.errors import DatasetFormatError

DEPTH_SCALE = 1000.0  # PNG units per metre (millimetres)
DEPTH_INVALID = 65535  # invalid value in simloc's depth PNGs (real 7-Scenes also uses 0)


def encode_depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """float32 metres (0 = invalid) -> uint16 millimetres, invalid = 65535."""
    f32 = np.float32
    with np.errstate(over="ignore"):  # depths past float32's range become inf, then invalid (below)
        mm = np.multiply(np.asarray(depth_m, dtype=np.float32), f32(DEPTH_SCALE))
    mm += f32(0.5)  # round half up (values are positive); in place, each step rounded as before
    np.minimum(mm, f32(DEPTH_INVALID), out=mm)  # 65535 mm and more (inf too) -> invalid
    np.copyto(mm, f32(DEPTH_INVALID), where=~(mm >= f32(1.0)))  # under 1 mm, and NaN -> invalid
    return mm.astype(np.uint16)


def decode_depth_mm(depth_png: np.ndarray, scale: float = DEPTH_SCALE) -> np.ndarray:
    """uint16 depth PNG values -> float32 metres; both 0 and 65535 read as invalid (0)."""
    raw = np.asarray(depth_png)
    if raw.dtype != np.uint16:
        raise ValueError(f"expected a uint16 depth image, got dtype {raw.dtype}")
    d = raw.astype(np.float32)
    d /= np.float32(scale)  # in place: the same values as a plain divide, one pass fewer
    np.putmask(d, (raw == 0) | (raw == DEPTH_INVALID), np.float32(0.0))
    return d


def encode_png(image: np.ndarray, rgb: bool) -> bytes:
    """PNG bytes of an HxWx3 uint8 RGB image (rgb=True) or an HxW uint16/uint8 image.

    simloc.format.png writes the file (libdeflate level 1, SUB-filtered rows): about 1.6x faster
    than OpenCV's libpng writer at level 1, with smaller files (benchmarks/sensors.py)."""
    if rgb != (np.ndim(image) == 3):
        raise ValueError(f"encode_png(rgb={rgb}) given a {np.shape(image)} image")
    return png.encode(image)


def write_color_png(path: str | os.PathLike, rgb: np.ndarray) -> None:
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected HxWx3 uint8 RGB, got {rgb.shape} {rgb.dtype}")
    atomic_write_bytes(path, encode_png(rgb, rgb=True))


def write_depth_png(path: str | os.PathLike, depth_m: np.ndarray) -> None:
    atomic_write_bytes(path, encode_png(encode_depth_mm(depth_m), rgb=False))


def read_depth_png(path: str | os.PathLike, scale: float = DEPTH_SCALE) -> np.ndarray:
    """Read a 16-bit depth PNG as float32 metres (0 = invalid). Never goes through an RGB loader."""
    path = Path(path)
    if not path.is_file():
        raise DatasetFormatError(f"{path}: depth image not found")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetFormatError(f"{path}: cannot decode depth image (corrupt or not an image)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetFormatError(
            f"{path}: expected a single-channel 16-bit depth PNG, got {raw.ndim}-D {raw.dtype}"
        )
    return decode_depth_mm(raw, scale)


def read_color(path: str | os.PathLike) -> np.ndarray:
    """Read a colour image (PNG or JPEG) as HxWx3 uint8 RGB."""
    path = Path(path)
    if not path.is_file():
        raise DatasetFormatError(f"{path}: colour image not found")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DatasetFormatError(f"{path}: cannot decode colour image (corrupt or not an image)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)  # the same bytes as bgr[..., ::-1], 3x faster at 640x480
