"""Fast seeded noise fields shared by the sensor models."""

from __future__ import annotations

import functools
from statistics import NormalDist

import cv2
import numpy as np

# 256 equiprobable Gaussian quantiles, rescaled to unit variance: one random byte -> one sample.
# The tails are cut at about 2.9 sigma, which image and depth noise never notice.
GAUSS_LUT = np.array([NormalDist().inv_cdf((i + 0.5) / 256) for i in range(256)], dtype=np.float32)
GAUSS_LUT /= GAUSS_LUT.std()


def byte_normal(shape, rng: np.random.Generator) -> np.ndarray:
    """float32 unit-variance Gaussian noise of `shape`, one random byte per sample (fast)."""
    n = int(np.prod(shape))
    b = np.frombuffer(rng.bytes(n), dtype=np.uint8)
    return GAUSS_LUT[b].reshape(shape)


@functools.lru_cache(maxsize=8)
def _axis_gain(n: int, s: int) -> np.ndarray:
    """1/std along one axis after cv2.resize(INTER_LINEAR) upsampling white noise by s."""
    x = (np.arange(n) + 0.5) / s - 0.5
    f = x - np.floor(x)
    var = (1 - f) ** 2 + f**2
    var[(x < 0) | (x > np.ceil(n / s) - 1)] = 1.0
    return 1.0 / np.sqrt(var)


@functools.lru_cache(maxsize=8)
def upsample_gain(h: int, w: int, s: int) -> np.ndarray:
    """(H, W) float32 factor that restores unit variance after `upsample(white, s)`."""
    return np.outer(_axis_gain(h, s), _axis_gain(w, s)).astype(np.float32)


def coarse_shape(h: int, w: int, s: int) -> tuple[int, int]:
    return -(-h // s), -(-w // s)


def upsample(small: np.ndarray, h: int, w: int, s: int) -> np.ndarray:
    """Bilinear upsampling of a coarse (ceil(H/s), ceil(W/s)) field to (H, W)."""
    if s == 1:
        return small
    big = cv2.resize(small, (small.shape[1] * s, small.shape[0] * s), interpolation=cv2.INTER_LINEAR)
    return big[:h, :w]


def correlated_normal(shape: tuple[int, int], cell: int, rng: np.random.Generator,
                      scale_coarse: np.ndarray | None = None) -> np.ndarray:
    """(H, W) float32 Gaussian field, unit variance, correlated over about `cell` pixels.

    scale_coarse: optional (ceil(H/cell), ceil(W/cell)) standard deviation per coarse cell,
    applied before upsampling (so the output's local std follows it smoothly).
    """
    h, w = shape
    small = byte_normal(coarse_shape(h, w, cell), rng)
    if scale_coarse is not None:
        small = small * scale_coarse
    if cell == 1:
        return small
    return upsample(small, h, w, cell) * upsample_gain(h, w, cell)
