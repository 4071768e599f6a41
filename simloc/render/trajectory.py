"""Handheld-like camera trajectories in a scene's free space.

Every sequence walks the scene's tour (a closed loop of waypoints) from its own starting
point, with its own smooth perturbations of position, speed and view direction, so that
test sequences revisit the space and viewing directions of the training sequences without
repeating them (random walks would not generalise). The camera looks outwards from the tour at the scene's content,
towards its look-at targets when the scene gives them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from simloc.errors import ParameterError, SimlocError
from simloc.geometry import look_at_many
from simloc.scene.build import BuiltScene
from simloc.scene.spec import CameraSpec


@dataclass
class SequencePlan:
    """One sequence of a render job: its number, frame count and split."""

    seq: int  # 1-based
    frames: int
    split: str  # "train" | "test"


@dataclass
class MotionConfig:
    """Perturbations around the tour; amplitudes are peak values, periods in seconds."""

    fps: float = 30.0
    lateral_m: float = 0.25  # sideways offset from the tour
    vertical_m: float = 0.12
    yaw_deg: float = 25.0  # view direction offsets
    pitch_deg: float = 8.0
    roll_deg: float = 3.0
    base_pitch_deg: float = -10.0  # people hold cameras looking slightly down
    jitter_m: float = 0.003  # hand tremor
    periods: tuple = (3.0, 12.0)


def smooth_noise(n: int, fps: float, rng: np.random.Generator, periods=(3.0, 12.0), k: int = 3) -> np.ndarray:
    """Band-limited noise in [-1, 1]: a sum of k sinusoids with random periods and phases."""
    t = np.arange(n) / fps
    out = np.zeros(n)
    for _ in range(k):
        p = rng.uniform(*periods)
        out += np.sin(2 * np.pi * t / p + rng.uniform(0, 2 * np.pi))
    return out / k


class Tour:
    """A closed, arc-length-parametrised cubic spline through waypoints (N, 3)."""

    def __init__(self, waypoints: np.ndarray):
        w = np.asarray(waypoints, float)
        closed = np.vstack([w, w[:1]])
        seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        if np.any(seg < 1e-6):
            raise SimlocError("camera path: consecutive waypoints coincide")
        u = np.concatenate([[0], np.cumsum(seg)])
        self.spline = CubicSpline(u, closed, bc_type="periodic")
        # arc-length table for uniform speed
        uu = np.linspace(0, u[-1], 4000)
        pts = self.spline(uu)
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        self._u, self._s = uu, s
        self.length = float(s[-1])
        self.center = w.mean(axis=0)

    def _u_of(self, s: np.ndarray) -> np.ndarray:
        return np.interp(np.mod(s, self.length), self._s, self._u)

    def position(self, s: np.ndarray) -> np.ndarray:
        return self.spline(self._u_of(s))

    def tangent(self, s: np.ndarray) -> np.ndarray:
        d = self.spline(self._u_of(s), 1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def default_tour(cam: CameraSpec) -> np.ndarray:
    """An ellipse inset in the camera volume at mid height (for scenes without a path)."""
    lo, hi = np.asarray(cam.volume_min), np.asarray(cam.volume_max)
    c, r = (lo + hi) / 2, (hi - lo) / 2 * 0.8
    a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    return np.stack([c[0] + r[0] * np.cos(a), c[1] + r[1] * np.sin(a), np.full_like(a, c[2])], axis=1)


def _push_out(scene: BuiltScene, p: np.ndarray, cmin: float, lo, hi, iters: int = 40) -> np.ndarray:
    """Move points with clearance < cmin along the clearance gradient until they have it."""
    p = p.copy()
    for _ in range(iters):
        c = scene.free.clearance_at(p)
        bad = c < cmin
        if not bad.any():
            break
        g = scene.free.gradient_at(p[bad])
        g /= np.linalg.norm(g, axis=1, keepdims=True) + 1e-9
        p[bad] += g * np.maximum(cmin - c[bad], scene.free.pitch * 0.5)[:, None]
        p = np.clip(p, lo, hi)
    return p


def plan_sequence(scene: BuiltScene, seq_index: int, n_sequences: int, n_frames: int, seed: int,
                  motion: MotionConfig | None = None) -> np.ndarray:
    """Camera-to-world poses (n_frames, 4, 4), OpenCV convention, for one sequence.

    seq_index: 0-based; sequences start at evenly spaced points of the tour.
    """
    if n_frames <= 0:
        raise ParameterError(f"n_frames must be positive, got {n_frames}")
    motion = motion or MotionConfig()
    cam = scene.spec.camera
    if cam is None:
        raise SimlocError(f"{scene.spec.source}: the scene has no [camera] section to plan trajectories in")
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 7919, seq_index])))
    tour = Tour(np.asarray(cam.path) if cam.path else default_tour(cam))
    fps = motion.fps
    lo, hi = np.asarray(cam.volume_min), np.asarray(cam.volume_max)

    # progress along the tour
    lo_v, hi_v = cam.speed
    v_mean = rng.uniform(lo_v + 0.25 * (hi_v - lo_v), hi_v - 0.15 * (hi_v - lo_v))
    v = v_mean * (1.0 + 0.4 * smooth_noise(n_frames, fps, rng, motion.periods))
    v = np.clip(v, 0.5 * cam.speed[0], cam.speed[1])
    s0 = tour.length * (seq_index / n_sequences + rng.uniform(-0.02, 0.02))
    s = s0 + np.concatenate([[0.0], np.cumsum(v[:-1]) / fps])

    base = tour.position(s)
    tan = tour.tangent(s)
    side = np.cross(tan, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side, axis=1, keepdims=True) + 1e-9
    p = base + motion.lateral_m * smooth_noise(n_frames, fps, rng, motion.periods)[:, None] * side
    p[:, 2] += motion.vertical_m * smooth_noise(n_frames, fps, rng, motion.periods)
    p = np.clip(p, lo, hi)
    p = _push_out(scene, p, cam.clearance, lo, hi)
    p = gaussian_filter1d(p, sigma=fps * 0.3, axis=0, mode="nearest")
    p = _push_out(scene, p, cam.clearance, lo, hi)
    p += motion.jitter_m * np.stack([gaussian_filter1d(rng.standard_normal(n_frames), 3) for _ in range(3)], 1) * 3
    c = scene.free.clearance_at(p)
    if c.min() < 0.5 * cam.clearance:
        raise SimlocError(
            f"{scene.spec.source}: could not keep sequence {seq_index + 1} {cam.clearance} m away from geometry "
            f"(closest {c.min():.2f} m); move the camera path or volume into free space"
        )

    # view direction: outwards from the tour, towards targets when there are any
    out = base - tour.center
    view = getattr(cam, "view", "outward")
    if view == "inward":  # an object in the middle of the tour
        out = -out
    elif view == "ahead":  # along the walking direction (stairs, corridors)
        out = tan.copy()
    out[:, 2] = 0
    out /= np.linalg.norm(out, axis=1, keepdims=True) + 1e-9
    if cam.look_at:
        tg = np.asarray(cam.look_at, float)
        bias = np.stack([smooth_noise(n_frames, fps, rng, (6.0, 20.0)) for _ in range(len(tg))], 1)
        d = tg[None] - p[:, None]  # (n, T, 3)
        dist = np.linalg.norm(d, axis=2) + 1e-9
        cosang = np.sum(d * out[:, None], axis=2) / dist
        logw = 4.0 * cosang - ((dist - cam.focus_distance) / 1.0) ** 2 + 1.0 * bias
        w = np.exp(logw - logw.max(axis=1, keepdims=True))
        focus = np.sum(w[..., None] * tg[None], axis=1) / w.sum(axis=1, keepdims=True)
        focus = gaussian_filter1d(focus, sigma=fps * 0.8, axis=0, mode="nearest")
        direction = focus - p
    else:
        direction = out.copy()
        direction[:, 2] = np.tan(np.radians(motion.base_pitch_deg))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    yaw = np.radians(motion.yaw_deg) * smooth_noise(n_frames, fps, rng, motion.periods)
    pitch = np.radians(motion.pitch_deg) * smooth_noise(n_frames, fps, rng, motion.periods)
    roll = np.radians(motion.roll_deg) * smooth_noise(n_frames, fps, rng, motion.periods)
    az = np.arctan2(direction[:, 1], direction[:, 0]) + yaw
    el = np.clip(np.arcsin(np.clip(direction[:, 2], -1, 1)) + pitch, np.radians(-60), np.radians(45))
    d2 = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    return look_at_many(p, p + d2, rolls=roll)


def motion_stats(T_world_cam: np.ndarray, fps: float = 30.0) -> dict:
    """Speed (m/s) and angular speed (deg/s) statistics of a pose sequence."""
    t = T_world_cam[:, :3, 3]
    v = np.linalg.norm(np.diff(t, axis=0), axis=1) * fps
    R = T_world_cam[:, :3, :3]
    rel = np.einsum("nji,njk->nik", R[:-1], R[1:])
    ang = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))) * fps
    return {"speed_median": float(np.median(v)), "speed_max": float(v.max()),
            "angular_median": float(np.median(ang)), "angular_max": float(ang.max())}
