"""The ideal depth sensor: rendered depth, invalid outside the working range, no noise."""

from __future__ import annotations

import numpy as np

from simloc.errors import ParameterError
from simloc.sensors.base import SENSORS, FrameContext, SensorModel


@SENSORS.register("ideal")
class IdealSensor(SensorModel):
    """Exact depth along the optical axis; 0 where nothing is hit or outside [min_depth, max_depth] m."""

    name = "ideal"

    def __init__(self, min_depth: float = 0.8, max_depth: float = 4.0):
        if not 0 <= min_depth < max_depth:
            raise ParameterError(f"ideal sensor: need 0 <= min_depth < max_depth, got {min_depth}, {max_depth}")
        self.min_depth = float(min_depth)
        self.max_depth = float(max_depth)

    def params(self) -> dict:
        return {"min_depth": self.min_depth, "max_depth": self.max_depth}

    def depth(self, depth_m: np.ndarray, ctx: FrameContext, rng: np.random.Generator) -> np.ndarray:
        d = np.asarray(depth_m, dtype=np.float32)
        out = d.copy()
        out[(d < self.min_depth) | (d > self.max_depth)] = 0.0
        return out
