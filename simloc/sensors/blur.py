"""The paper's convolved depth (FusionLoc, Fig. 2): the ideal sensor's depth smoothed by a
k x k box convolution, so depth edges smear into points floating between surfaces.

Invalid pixels (0) do not pull the average towards zero: the convolution is normalised by the
number of valid pixels under the kernel (normalised convolution); a pixel with no valid
neighbour stays invalid.
"""

from __future__ import annotations

import cv2
import numpy as np

from simloc.errors import ParameterError
from simloc.sensors.base import SENSORS, FrameContext, SensorModel
from simloc.sensors.ideal import IdealSensor


def box_blur_depth(depth_m: np.ndarray, kernel: int) -> np.ndarray:
    """Normalised k x k box convolution of a depth map (H, W) float32 metres, 0 = invalid."""
    if kernel < 1 or kernel % 2 == 0:
        raise ParameterError(f"kernel must be an odd positive size, got {kernel}")
    d = np.asarray(depth_m, np.float32)
    valid = (d > 0).astype(np.float32)
    num = cv2.blur(d * valid, (kernel, kernel), borderType=cv2.BORDER_CONSTANT)
    den = cv2.blur(valid, (kernel, kernel), borderType=cv2.BORDER_CONSTANT)
    out = np.zeros_like(d)
    ok = den > 1e-6
    out[ok] = num[ok] / den[ok]
    return out


@SENSORS.register("blur11")
class BlurSensor(SensorModel):
    """Ideal depth (working range applied), then a `kernel` x `kernel` box convolution (11 by default)."""

    name = "blur11"
    native_size = (640, 480)  # pixel sizes are on the physical 640x480 grid (simloc.sensors.scale)

    def __init__(self, kernel: int = 11, min_depth: float = 0.8, max_depth: float = 4.0):
        self.kernel = int(kernel)
        if self.kernel < 1 or self.kernel % 2 == 0:
            raise ParameterError(f"blur11: kernel must be an odd positive size, got {kernel}")
        self.ideal = IdealSensor(min_depth, max_depth)

    def params(self) -> dict:
        return {"kernel": self.kernel, **self.ideal.params()}

    def depth(self, depth_m: np.ndarray, ctx: FrameContext, rng: np.random.Generator) -> np.ndarray:
        return box_blur_depth(self.ideal.depth(depth_m, ctx, rng), self.kernel)
