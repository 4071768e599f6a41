"""The Microsoft 7-Scenes file format: pose files, split files, depth and colour PNGs and
`camera.json`, read and written the same way by simloc and fusionloc.

Readers accept the quirks of real files (tab-separated poses with a trailing tab, CRLF line
ends, 3-digit exponents; other datasets in the same naming use commas or spaces). Writers
are atomic: data goes to a temporary name in the same folder, then `os.replace`.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from simloc.geometry import check_rigid

DEPTH_SCALE = 1000.0  # PNG units per metre (millimetres)
DEPTH_INVALID = 65535  # invalid value in simloc's depth PNGs (real 7-Scenes also uses 0)
SEVEN_SCENES_DEPTH_F = 585.0
SEVEN_SCENES_COLOR_F = 525.0


class DatasetFormatError(ValueError):
    """A dataset file is missing, unreadable or malformed. The message names the file."""


def sequence_dir_name(seq: int) -> str:
    """Folder name of sequence `seq` (1-based), e.g. 'seq-01'."""
    return f"seq-{seq:02d}"


def frame_stem(index: int) -> str:
    """File stem of frame `index` (0-based), e.g. 'frame-000000'."""
    return f"frame-{index:06d}"


# ---------------------------------------------------------------- atomic writes

def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` so that `path` either does not exist or is complete."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


# ---------------------------------------------------------------- poses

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


# ---------------------------------------------------------------- splits

_SPLIT_LINE = re.compile(r"^\s*sequence\s*(\d+)\s*$", re.IGNORECASE)


def read_split(path: str | os.PathLike) -> list[int]:
    """Sequence numbers listed in a TrainSplit.txt / TestSplit.txt ('sequenceN' per line)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetFormatError(f"{path}: split file not found") from None
    seqs = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        m = _SPLIT_LINE.match(line)
        if not m:
            raise DatasetFormatError(f"{path}:{n}: expected 'sequenceN', got {line.strip()!r}")
        seqs.append(int(m.group(1)))
    if not seqs:
        raise DatasetFormatError(f"{path}: split file lists no sequence")
    return seqs


def write_split(path: str | os.PathLike, sequences: list[int]) -> None:
    atomic_write_text(path, "".join(f"sequence{s}\n" for s in sequences))


# ---------------------------------------------------------------- images

def encode_depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """float32 metres (0 = invalid) -> uint16 millimetres, invalid = 65535."""
    d = np.asarray(depth_m, dtype=np.float32)
    mm = d * np.float32(DEPTH_SCALE) + np.float32(0.5)  # round half up (values are positive)
    valid = (mm >= 1.0) & (mm < DEPTH_INVALID)  # also False for NaN
    return np.where(valid, mm, DEPTH_INVALID).astype(np.uint16)


def decode_depth_mm(depth_png: np.ndarray, scale: float = DEPTH_SCALE) -> np.ndarray:
    """uint16 depth PNG values -> float32 metres; both 0 and 65535 read as invalid (0)."""
    raw = np.asarray(depth_png)
    if raw.dtype != np.uint16:
        raise ValueError(f"expected a uint16 depth image, got dtype {raw.dtype}")
    d = raw.astype(np.float32) / np.float32(scale)
    d[(raw == 0) | (raw == DEPTH_INVALID)] = 0.0
    return d


def encode_png(image: np.ndarray, rgb: bool) -> bytes:
    """PNG bytes of an HxWx3 uint8 RGB image (rgb=True) or an HxW uint16/uint8 image.

    simloc.png writes the file (ISA-L deflate, SUB-filtered rows): about 3.5x faster than
    OpenCV's libpng writer at level 1 for files of the same size (benchmarks/sensors.py)."""
    from simloc import png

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
    import cv2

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
    import cv2

    path = Path(path)
    if not path.is_file():
        raise DatasetFormatError(f"{path}: colour image not found")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DatasetFormatError(f"{path}: cannot decode colour image (corrupt or not an image)")
    return np.ascontiguousarray(bgr[..., ::-1])


# ---------------------------------------------------------------- camera.json

@dataclass
class PinholeIntrinsics:
    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, sx: float, sy: float) -> PinholeIntrinsics:
        return PinholeIntrinsics(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)


@dataclass
class CameraRig:
    """Intrinsics of the depth and colour cameras and the colour-from-depth extrinsic.

    Poses follow the depth camera (as in 7-Scenes). `T_color_depth` maps depth-camera
    coordinates to colour-camera coordinates (identity when depth is registered to colour).
    """

    width: int = 640
    height: int = 480
    depth: PinholeIntrinsics = field(
        default_factory=lambda: PinholeIntrinsics(585.0, 585.0, 320.0, 240.0)
    )
    color: PinholeIntrinsics = field(
        default_factory=lambda: PinholeIntrinsics(585.0, 585.0, 320.0, 240.0)
    )
    T_color_depth: list = field(default_factory=lambda: np.eye(4).tolist())
    depth_scale: float = DEPTH_SCALE
    depth_invalid: int = DEPTH_INVALID
    registered: bool = True

    def to_json(self) -> dict:
        d = asdict(self)
        d["T_color_depth"] = np.asarray(self.T_color_depth, dtype=float).tolist()
        return d

    @classmethod
    def from_json(cls, d: dict, source: str = "camera.json") -> CameraRig:
        try:
            rig = cls(
                width=int(d["width"]),
                height=int(d["height"]),
                depth=PinholeIntrinsics(**{k: float(d["depth"][k]) for k in ("fx", "fy", "cx", "cy")}),
                color=PinholeIntrinsics(**{k: float(d["color"][k]) for k in ("fx", "fy", "cx", "cy")}),
                T_color_depth=np.asarray(d.get("T_color_depth", np.eye(4)), dtype=float).tolist(),
                depth_scale=float(d.get("depth_scale", DEPTH_SCALE)),
                depth_invalid=int(d.get("depth_invalid", DEPTH_INVALID)),
                registered=bool(d.get("registered", True)),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise DatasetFormatError(f"{source}: malformed camera description ({e!r})") from None
        check_rigid(np.asarray(rig.T_color_depth), what=f"{source}: T_color_depth")
        return rig

    @classmethod
    def seven_scenes_default(cls) -> CameraRig:
        """What real 7-Scenes ships without a camera.json: depth f = 585, colour f = 525."""
        T = np.eye(4)
        T[:3, 3] = [-0.0256, 0.0001, 0.0020]  # kapture's colour<-depth registration, metres
        return cls(
            depth=PinholeIntrinsics(585.0, 585.0, 320.0, 240.0),
            color=PinholeIntrinsics(525.0, 525.0, 320.0, 240.0),
            T_color_depth=T.tolist(),
            registered=False,
        )


def read_camera_json(path: str | os.PathLike) -> CameraRig:
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetFormatError(f"{path}: camera.json not found") from None
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetFormatError(f"{path}: cannot parse camera.json ({e})") from None
    return CameraRig.from_json(d, source=str(path))


def write_camera_json(path: str | os.PathLike, rig: CameraRig) -> None:
    atomic_write_json(path, rig.to_json())
