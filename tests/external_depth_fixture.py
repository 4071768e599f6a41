"""A stand-in 'depth estimator' for the external-sensor test: fn(rgb, K) -> depth in metres."""

import numpy as np


def constant_depth(rgb, K):
    return np.full(rgb.shape[:2], 2.5, np.float32)
