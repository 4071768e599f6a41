"""Pose parametrisation for regression: log-quaternions and translation normalisation.

Quaternions are (w, x, y, z) with w >= 0 (the project's convention, docs/format.md). The log-quaternion of a unit
quaternion q = (w, v) is `(v / |v|) * arccos(w)` (zero when v = 0), so |log q| is half the
rotation angle; `qexp` is its inverse. Both exist for numpy arrays and torch tensors.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from simloc.geometry import quaternion_to_rotation, rotation_to_quaternion

_EPS = 1e-8


def _check_last(x, n: int, what: str) -> None:
    if x.shape[-1] != n:
        raise ValueError(f"{what}: expected shape (..., {n}), got {tuple(x.shape)}")


def qlog(q):
    """Unit quaternions (..., 4) (w, x, y, z) -> log-quaternions (..., 3).

    The hemisphere is fixed first (q and -q are the same rotation), so the result has
    norm in [0, pi/2]. Accepts numpy arrays or torch tensors and returns the same kind.
    """
    _check_last(q, 4, "qlog")
    if isinstance(q, torch.Tensor):
        q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
        q = torch.where(q[..., :1] < 0, -q, q)
        w, v = q[..., :1], q[..., 1:]
        n = v.norm(dim=-1, keepdim=True)
        angle = torch.atan2(n, w)  # = arccos(w) for unit q, stable near 0
        return torch.where(n > _EPS, v / n.clamp_min(_EPS) * angle, v)
    q = np.asarray(q, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _EPS)
    q = np.where(q[..., :1] < 0, -q, q)
    w, v = q[..., :1], q[..., 1:]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = np.arctan2(n, w)
    return np.where(n > _EPS, v / np.maximum(n, _EPS) * angle, v)


def qexp(logq):
    """Log-quaternions (..., 3) -> unit quaternions (..., 4) (w, x, y, z), w >= 0 when
    |log q| <= pi/2. Numpy in, numpy out; torch in, torch out."""
    _check_last(logq, 3, "qexp")
    if isinstance(logq, torch.Tensor):
        n = logq.norm(dim=-1, keepdim=True)
        sinc = torch.where(n > _EPS, torch.sin(n) / n.clamp_min(_EPS), torch.ones_like(n))
        return torch.cat([torch.cos(n), logq * sinc], dim=-1)
    logq = np.asarray(logq, dtype=np.float64)
    n = np.linalg.norm(logq, axis=-1, keepdims=True)
    sinc = np.where(n > _EPS, np.sin(n) / np.maximum(n, _EPS), 1.0)
    return np.concatenate([np.cos(n), logq * sinc], axis=-1)


def pose_to_tq(T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """4x4 (or (..., 4, 4)) camera-to-world poses -> translation (..., 3) m, quaternion (..., 4)."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"expected (..., 4, 4) poses, got {T.shape}")
    return T[..., :3, 3].copy(), rotation_to_quaternion(T[..., :3, :3])


def tq_to_pose(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Translation (..., 3) m and quaternion (..., 4) -> 4x4 camera-to-world poses."""
    t = np.asarray(t, dtype=np.float64)
    R = quaternion_to_rotation(q)
    T = np.zeros((*t.shape[:-1], 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


@dataclass
class PoseNormalization:
    """Translation normalisation used for regression: t_norm = (t - mean) / scale.

    `mean` (3,) metres in the dataset's world frame, `scale` a scalar in metres (the RMS
    distance of training positions from their mean). Stored in checkpoints so that
    predictions come back in the dataset's own world frame.
    """

    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 1.0

    @classmethod
    def fit(cls, t_world: np.ndarray) -> PoseNormalization:
        t = np.asarray(t_world, dtype=np.float64)
        if t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
            raise ValueError(f"expected translations of shape (N>0, 3), got {t.shape}")
        mean = t.mean(axis=0)
        scale = float(np.sqrt(((t - mean) ** 2).sum(axis=1).mean()))
        return cls(tuple(float(v) for v in mean), max(scale, 1e-3))

    def normalize(self, t_world):
        mean = np.asarray(self.mean)
        if isinstance(t_world, torch.Tensor):
            mean = torch.as_tensor(mean, dtype=t_world.dtype, device=t_world.device)
        return (t_world - mean) / self.scale

    def denormalize(self, t_norm):
        mean = np.asarray(self.mean)
        if isinstance(t_norm, torch.Tensor):
            mean = torch.as_tensor(mean, dtype=t_norm.dtype, device=t_norm.device)
        return t_norm * self.scale + mean

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PoseNormalization:
        return cls(tuple(float(v) for v in d["mean"]), float(d["scale"]))
