"""The interface every sensor model implements, and the registry that finds them by name."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from simloc.errors import ParameterError
from simloc.format.registry import Registry

# Bits of the per-pixel material flag image that the renderer produces.
FLAG_IR_ABSORBING = 1
FLAG_SPECULAR = 2
FLAG_UNOBSERVED = 4  # a digital twin has no surface here: no source frame saw it (depth invalid)


@dataclass
class FrameContext:
    """What a sensor model may use besides the ideal images.

    K_depth: (3, 3) intrinsics of the depth camera, pixels.
    material_flags: (H, W) uint8 bitmask of FLAG_* per pixel, or None.
    T_world_cam: (4, 4) camera-to-world pose of this frame (OpenCV), or None.
    T_world_cam_prev: pose of the previous frame of the sequence, or None (first frame).
    fps: frame rate of the sequence, Hz.
    seed, sequence, frame_index: the dataset seed, sequence number and 0-based frame number,
    or None. Slow effects that must not depend on rendering order (exposure and white-balance
    drift of kinect_v1's colour camera) are derived from them; they are off when these are None.
    rgb: (H, W, 3) uint8 ideal colour image of the depth camera's view, or None.
    render_view: callable (T_world_cam, K) -> (rgb, depth_m) that renders another view of the
    scene (stereo sensors render their second camera with it), or None where no renderer is
    available (`simloc degrade`).
    """

    K_depth: np.ndarray
    material_flags: np.ndarray | None = None
    T_world_cam: np.ndarray | None = None
    T_world_cam_prev: np.ndarray | None = None
    fps: float = 30.0
    seed: int | None = None
    sequence: int | None = None
    frame_index: int | None = None
    rgb: np.ndarray | None = None
    render_view: Callable | None = None


class SensorModel:
    """Turns ideal rendered images into what a sensor delivers.

    Subclasses set `name`, accept their parameters as keyword arguments in `__init__`,
    report them in `params()` (stored in manifest.json) and override `depth` and/or `color`.
    Both take an explicit `numpy.random.Generator`: the same generator state gives the same
    output.
    """

    name = "base"
    # The physical sensor's pixel grid (W, H) its pixel-sized effects are defined on; None for a
    # resolution-free model. See simloc.sensors.scale: the model runs on that grid, then its
    # output is resampled to the dataset's size by `resample` ("nearest", "median" or "off").
    native_size: tuple[int, int] | None = None
    resample: str = "nearest"

    def params(self) -> dict:
        return {}

    def depth(self, depth_m: np.ndarray, ctx: FrameContext, rng: np.random.Generator) -> np.ndarray:
        """depth_m: (H, W) float32 metres, 0 = nothing hit. Returns (H, W) float32, 0 = invalid."""
        return depth_m

    def color(self, rgb: np.ndarray, ctx: FrameContext, rng: np.random.Generator) -> np.ndarray:
        """rgb: (H, W, 3) uint8. Returns (H, W, 3) uint8."""
        return rgb


SENSORS: Registry[type[SensorModel]] = Registry("sensor")


def get_sensor(name: str, **params) -> SensorModel:
    """Instantiate the sensor model registered as `name` with `params`.

    `resample` (every sensor): how a model with a native pixel grid meets another output size,
    "nearest" (default), "median" or "off" (see simloc.sensors.scale).
    Raises UnknownNameError listing the known sensors, or ValueError for a bad parameter.
    """
    cls = SENSORS.get(name)
    params = dict(params)
    resample = params.pop("resample", "nearest")
    if resample not in ("nearest", "median", "off"):
        raise ParameterError(f"sensor {name!r}: resample must be nearest, median or off, got {resample!r}")
    try:
        sensor = cls(**params)
    except TypeError as e:
        raise ParameterError(f"sensor {name!r}: bad parameters {params} ({e})") from None
    sensor.resample = resample
    return sensor


def sensor_names() -> list[str]:
    return SENSORS.names()


def frame_rng(seed: int, sequence: int, frame: int, stream: int = 0) -> np.random.Generator:
    """The generator for one frame: independent of the order in which frames are made."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, sequence, frame, stream])))
