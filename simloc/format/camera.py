"""`camera.json`: intrinsics of the depth and colour cameras, image size, depth scale and the
colour <- depth extrinsic; and the real 7-Scenes rig for folders that have no camera.json."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from simloc.format.atomic import atomic_write_json
from simloc.format.errors import DatasetFormatError
from simloc.format.images import DEPTH_INVALID, DEPTH_SCALE
from simloc.format.validate import check_shape
from simloc.geometry import check_rigid

SEVEN_SCENES_DEPTH_F = 585.0
SEVEN_SCENES_COLOR_F = 525.0
# 7-Scenes' colour <- depth extrinsic (depth-camera to colour-camera coordinates, metres): the
# Kinect calibration published with kapture's 7-Scenes rig and used by ACE's setup_7scenes.py
# and visloc_pseudo_gt_limitations (LIRIS Kinect calibration). 2.56 cm of translation and a
# rotation of 0.669 degrees, about 6 px at f = 525.
SEVEN_SCENES_T_COLOR_DEPTH = (
    (9.9996518012567637e-01, 2.6765126468950343e-03, -7.9041012313000904e-03, -2.5558943178152542e-02),
    (-2.7409311281316700e-03, 9.9996302803027592e-01, -8.1504520778013286e-03, 1.0109636268061706e-04),
    (7.8819942130445332e-03, 8.1718328771890631e-03, 9.9993554558014031e-01, 2.0318321729487039e-03),
    (0.0, 0.0, 0.0, 1.0),
)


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


_INTRINSICS = {"fx": float, "fy": float, "cx": float, "cy": float}
CAMERA_SHAPE = {"width": int, "height": int, "depth": _INTRINSICS, "color": _INTRINSICS,
                "T_color_depth?": [[float]], "depth_scale?": float, "depth_invalid?": int, "registered?": bool}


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
            check_shape(d, CAMERA_SHAPE, source)
        except DatasetFormatError as e:
            raise DatasetFormatError(str(e).replace(f"{source}: ", f"{source}: malformed camera description: ", 1)) \
                from None
        for side in ("width", "height"):
            if d[side] <= 0:
                raise DatasetFormatError(f"{source}: field '{side}': expected a positive integer, got {d[side]}")
        for cam in ("depth", "color"):
            if d[cam]["fx"] <= 0 or d[cam]["fy"] <= 0:
                raise DatasetFormatError(f"{source}: field '{cam}.fx/fy': expected positive focal lengths")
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
        try:
            check_rigid(np.asarray(rig.T_color_depth), what=f"{source}: T_color_depth")
        except ValueError as e:
            raise DatasetFormatError(str(e)) from None
        return rig

    @classmethod
    def seven_scenes_default(cls) -> CameraRig:
        """What real 7-Scenes ships without a camera.json: depth f = 585, colour f = 525."""
        return cls(
            depth=PinholeIntrinsics(585.0, 585.0, 320.0, 240.0),
            color=PinholeIntrinsics(525.0, 525.0, 320.0, 240.0),
            T_color_depth=seven_scenes_T_color_depth().tolist(),
            registered=False,
        )


def seven_scenes_T_color_depth() -> np.ndarray:
    """(4, 4) float64 colour <- depth transform of the real 7-Scenes Kinect (rotation included)."""
    return np.array(SEVEN_SCENES_T_COLOR_DEPTH, dtype=np.float64)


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


def read_rig(root: str | os.PathLike) -> CameraRig:
    """camera.json of a scene folder, or the real 7-Scenes rig when there is none."""
    path = Path(root) / "camera.json"
    if path.is_file():
        return read_camera_json(path)
    return CameraRig.seven_scenes_default()
