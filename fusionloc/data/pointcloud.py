"""Pseudo-LiDAR: depth maps back-projected to camera-frame points, point sampling, and the
registration of depth to the colour camera.

Points follow the OpenCV camera frame of the depth camera: x = z (u - cx) / fx,
y = z (v - cy) / fy, z = D(u, v), metres, valid pixels only (depth 0 = invalid). The maths of the
back-projection is kornia's `depth_to_3d_v2`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
from kornia.geometry.depth import depth_to_3d_v2

from fusionloc.errors import ConfigError, FusionlocError
from simloc.format import CameraRig, PinholeIntrinsics

log = logging.getLogger("fusionloc.data.pointcloud")


def backproject_depth(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Depth (B, H, W) metres and intrinsics (B, 3, 3) -> points (B, H, W, 3) metres in the
    camera frame (invalid pixels, depth 0, give the point (0, 0, 0))."""
    if depth.ndim != 3:
        raise ValueError(f"expected depth of shape (B, H, W), got {tuple(depth.shape)}")
    if K.shape != (depth.shape[0], 3, 3):
        raise ValueError(f"expected K of shape ({depth.shape[0]}, 3, 3), got {tuple(K.shape)}")
    return depth_to_3d_v2(depth, K.to(depth.dtype))


def depth_to_points(depth_m: np.ndarray, intr: PinholeIntrinsics) -> np.ndarray:
    """(H, W) float32 metres (0 = invalid) -> (M, 3) float32 points of the valid pixels."""
    d = np.asarray(depth_m, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"expected an (H, W) depth map, got shape {d.shape}")
    K = torch.from_numpy(intr.matrix().astype(np.float32))[None]
    pts = backproject_depth(torch.from_numpy(d)[None], K)[0]
    valid = torch.from_numpy((d > 0) & np.isfinite(d))
    return pts[valid].numpy()


@dataclass
class SamplingConfig:
    """num_points per frame; method 'random' or 'fps' (farthest point sampling over a random
    pre-selection of fps_pool * num_points points); frames with fewer than num_points valid
    points are sampled with replacement and flagged (policy 'replace') or rejected
    ('skip': `sample_points` raises FewPointsError and the dataset skips the frame with a
    warning). min_points: below this a frame is always rejected."""

    num_points: int = 1024
    method: str = "random"
    policy: str = "replace"
    min_points: int = 16
    fps_pool: int = 4

    def __post_init__(self):
        if self.method not in ("random", "fps"):
            raise ConfigError(f"unknown sampling method {self.method!r}; expected random or fps")
        if self.policy not in ("replace", "skip"):
            raise ConfigError(f"unknown few-points policy {self.policy!r}; expected replace or skip")
        if self.num_points < 1:
            raise ConfigError(f"num_points must be >= 1, got {self.num_points}")


class FewPointsError(FusionlocError, ValueError):
    """A frame has too few valid depth pixels for the sampling policy."""


def farthest_point_sample_np(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (n,) of farthest point sampling over (M, 3) points, random first point."""
    m = len(points)
    idx = np.empty(n, dtype=np.int64)
    dist = np.full(m, np.inf)
    cur = int(rng.integers(m))
    for i in range(n):
        idx[i] = cur
        dist = np.minimum(dist, ((points - points[cur]) ** 2).sum(1))
        cur = int(np.argmax(dist))
    return idx


def sample_points(
    points: np.ndarray, cfg: SamplingConfig, rng: np.random.Generator
) -> tuple[np.ndarray, bool]:
    """(M, 3) points -> (num_points, 3) float32 sample and a flag that is True when the frame
    had fewer than num_points points (sampled with replacement)."""
    m = len(points)
    n = cfg.num_points
    if m < max(cfg.min_points, 1) or (m < n and cfg.policy == "skip"):
        raise FewPointsError(f"{m} valid depth points, {n} wanted (policy {cfg.policy!r})")
    if m < n:
        return points[rng.integers(0, m, size=n)].astype(np.float32), True
    if cfg.method == "random":
        return points[rng.choice(m, size=n, replace=False)].astype(np.float32), False
    pool = points[rng.choice(m, size=min(m, n * cfg.fps_pool), replace=False)]
    return pool[farthest_point_sample_np(pool, n, rng)].astype(np.float32), False


def register_depth_to_color(depth_m: np.ndarray, rig: CameraRig) -> np.ndarray:
    """Re-project a depth map (H, W) metres from the depth camera into the colour camera's
    pixel grid (same size), keeping the nearest surface per pixel; 0 = no data.

    Uses rig.depth intrinsics, rig.T_color_depth (depth-camera to colour-camera coordinates)
    and rig.color intrinsics. Identity when the rig says depth is already registered.
    """
    if rig.registered:
        return depth_m
    d = np.asarray(depth_m, dtype=np.float32)
    h, w = d.shape
    pts = depth_to_points(d, rig.depth).astype(np.float64)
    T = np.asarray(rig.T_color_depth, dtype=np.float64)
    pc = pts @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2]
    keep = z > 1e-6
    pc, z = pc[keep], z[keep]
    c = rig.color
    u = np.round(c.fx * pc[:, 0] / z + c.cx).astype(np.int64)
    v = np.round(c.fy * pc[:, 1] / z + c.cy).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v, z = u[inside], v[inside], z[inside]
    out = np.full(h * w, np.inf)
    np.minimum.at(out, v * w + u, z)
    out[~np.isfinite(out)] = 0.0
    return out.reshape(h, w).astype(np.float32)
