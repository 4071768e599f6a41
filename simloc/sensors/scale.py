"""A sensor model at its physical pixel grid whatever the output size (`--width/--height`).

A sensor's pixel-sized effects (kinect_v1's 6-px noise cells, 5-px correlation window, 3x3 edge
test, 8 dead right columns; stereo's matching block; blur11's kernel) are sizes on the physical
sensor's 640x480 grid. Applied to a 160x120 image they cover 4x more of the scene than on the
real camera. `SensorScale` runs the model on the sensor's native grid instead and resamples its
output to the requested size:

- the native grid is the output grid refined by an integer factor k = round(native_width /
  width) (k = 1, nothing changes, when the output is at least as wide as the sensor);
- `native_K` places the native pixels so that native pixel (k v + k//2, k u + k//2) looks along
  exactly the ray of output pixel (v, u) (OpenGL/pyrender convention: pixel i spans [i, i+1]);
  so the ideal depth and the material flags downsample by plain nearest sampling to exactly the
  images a render at the output size gives;
- depth (`depth_rule`): "nearest" (default) keeps that one sample per output pixel, as a user
  resizing real Kinect depth with nearest does: hole fraction, hole placement, dead band and
  per-pixel noise keep their native statistics in expectation; "median" takes the lower median
  of the valid samples of each k x k block when at least half are valid, else 0 (a measured
  value, never an average across an edge; its noise is lower than one native pixel's);
  "off" runs the model at the output size (the behaviour before, for reproducing old data);
- colour: area averaging (cv2.INTER_AREA), as a camera's binned pixels integrate light.

`simloc render` renders the ideal images at the native size (faithful; costs k^2 more render
and sensor time). `simloc degrade` has only the output-size ideal depth: it upsamples it by
pixel replication (`to_native`) before the model runs, which keeps edge positions to within
half an output pixel but not the native geometry inside each block.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from simloc.errors import ParameterError

DEPTH_RULES = ("nearest", "median", "off")


@dataclass(frozen=True)
class SensorScale:
    """How a sensor model runs for one output size. factor 1: at the output size itself."""

    width: int
    height: int
    factor: int = 1
    depth_rule: str = "nearest"
    native_size: tuple[int, int] | None = None  # the sensor's (W, H); None: resolution-free

    @property
    def native_width(self) -> int:
        return self.width * self.factor

    @property
    def native_height(self) -> int:
        return self.height * self.factor

    def native_K(self, K: np.ndarray) -> np.ndarray:
        """(3, 3) intrinsics of the native grid from the output grid's K (pixels)."""
        k = self.factor
        Kn = np.array(K, dtype=np.float64, copy=True)
        if k == 1:
            return Kn
        shift = (k // 2 + 0.5) - k / 2.0  # 0.5 for even k, 0 for odd k
        Kn[0, 0] *= k
        Kn[1, 1] *= k
        Kn[0, 1] *= k
        Kn[0, 2] = k * Kn[0, 2] + shift
        Kn[1, 2] = k * Kn[1, 2] + shift
        return Kn

    # -------------------------------------------------------- native -> output

    def _check_native(self, img: np.ndarray, what: str) -> None:
        if img.shape[:2] != (self.native_height, self.native_width):
            raise ValueError(f"{what}: expected a ({self.native_height}, {self.native_width}) native image, "
                             f"got shape {img.shape}")

    def pick(self, img: np.ndarray) -> np.ndarray:
        """Nearest sampling: the native pixel on each output pixel's ray (any dtype, (H, W[, C]))."""
        k = self.factor
        if k == 1:
            return img
        self._check_native(img, "pick")
        return np.ascontiguousarray(img[k // 2::k, k // 2::k])

    def depth_to_output(self, depth_m: np.ndarray) -> np.ndarray:
        """(kH, kW) float32 metres, 0 = invalid -> (H, W) by `depth_rule`."""
        if self.factor == 1:
            return depth_m
        if self.depth_rule == "median":
            return block_median_valid(depth_m, self.factor)
        return self.pick(depth_m)

    def color_to_output(self, rgb: np.ndarray) -> np.ndarray:
        """(kH, kW, 3) uint8 -> (H, W, 3) uint8 by area averaging."""
        if self.factor == 1:
            return rgb
        self._check_native(rgb, "color_to_output")
        return cv2.resize(rgb, (self.width, self.height), interpolation=cv2.INTER_AREA)

    # -------------------------------------------------------- output -> native (degrade)

    def to_native(self, img: np.ndarray | None) -> np.ndarray | None:
        """(H, W) image -> (kH, kW) by pixel replication (degrade's ideal depth and flags)."""
        if img is None or self.factor == 1:
            return img
        if img.shape[:2] != (self.height, self.width):
            raise ValueError(f"to_native: expected a ({self.height}, {self.width}) image, got shape {img.shape}")
        k = self.factor
        return np.ascontiguousarray(np.repeat(np.repeat(img, k, axis=0), k, axis=1))

    def to_json(self) -> dict:
        """What manifest.json records under sensor.resolution."""
        return {
            "native_size": list(self.native_size) if self.native_size else None,
            "factor": self.factor,
            "model_size": [self.native_width, self.native_height],
            "output_size": [self.width, self.height],
            "depth_resample": self.depth_rule if self.factor > 1 else "none",
            "color_resample": "area" if self.factor > 1 else "none",
        }


def block_median_valid(depth_m: np.ndarray, k: int) -> np.ndarray:
    """(kH, kW) float32 metres, 0 = invalid -> (H, W): the lower median of each k x k block's
    valid samples where at least half the block is valid, else 0. Always one measured value."""
    d = np.asarray(depth_m, dtype=np.float32)
    H, W = d.shape[0] // k, d.shape[1] // k
    blocks = d[:H * k, :W * k].reshape(H, k, W, k).transpose(0, 2, 1, 3).reshape(H, W, k * k)
    valid = blocks > 0
    n = valid.sum(axis=2)
    s = np.sort(np.where(valid, blocks, np.float32(np.inf)), axis=2)
    idx = np.maximum(n - 1, 0) // 2
    med = np.take_along_axis(s, idx[..., None], axis=2)[..., 0]
    return np.where(2 * n >= k * k, med, np.float32(0.0)).astype(np.float32)


def sensor_scale(sensor, width: int, height: int) -> SensorScale:
    """The SensorScale for `sensor` (its `native_size` and `resample`) at width x height."""
    rule = getattr(sensor, "resample", "nearest")
    if rule not in DEPTH_RULES:
        raise ParameterError(f"sensor {sensor.name!r}: resample must be one of {', '.join(DEPTH_RULES)}, got {rule!r}")
    native = getattr(sensor, "native_size", None)
    factor = 1
    if native is not None and rule != "off" and width < native[0]:
        factor = max(1, int(round(native[0] / width)))
    return SensorScale(int(width), int(height), factor, rule, tuple(native) if native else None)


def sensor_record(sensor, scale: SensorScale) -> dict:
    """manifest.json's `sensor` entry: name, params and how the model met the output size."""
    return {"name": sensor.name, "params": sensor.params(), "resolution": scale.to_json()}
