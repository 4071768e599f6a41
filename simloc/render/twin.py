"""New views of a digital twin (`simloc render --scene TWIN.ply --trajectory DIR [--jitter ...]`).

A twin (a mesh written by `simloc reconstruct`, with `TWIN.json` beside it) has no surface where
no source frame looked: such pixels are invalid depth and carry `FLAG_UNOBSERVED` in material.png.

`--jitter 0.2m,15deg --copies K` replays every recorded pose K times, each moved by a seeded random
rigid perturbation: the camera centre by a uniform draw in the ball of the given radius, the
orientation by a rotation about a uniform random axis through an angle uniform in [0, max] (so
the view direction turns by at most max). A draw is kept when the straight path from the recorded
camera centre to the new one stays in the scene's free space (clearance of at least
`min(MIN_CLEARANCE, clearance at the recorded centre)`, so it crosses no surface) and, for a
twin, when at most `--max-unobserved` of its pixels see no surface; otherwise it is re-drawn, up
to MAX_DRAWS times, after which the recorded pose itself is written (and counted).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from simloc.errors import ParameterError
from simloc.geometry import axis_angle_to_rotation
from simloc.render.trajectory_io import Replay, Trajectory
from simloc.sensors.base import FLAG_UNOBSERVED

MIN_CLEARANCE = 0.1  # metres between a jittered camera's path and the nearest surface
MAX_DRAWS = 20
_JITTER = re.compile(r"^\s*([0-9.eE+-]+)\s*m\s*,\s*([0-9.eE+-]+)\s*deg\s*$")


@dataclass(frozen=True)
class Jitter:
    """Bounds of a random rigid perturbation: translation (metres) and rotation (radians)."""

    max_translation: float
    max_rotation: float

    def to_json(self) -> dict:
        return {"max_translation_m": self.max_translation, "max_rotation_deg": float(np.degrees(self.max_rotation))}


def parse_jitter(text: str) -> Jitter:
    """'0.2m,15deg' -> Jitter(0.2, radians(15))."""
    m = _JITTER.match(text or "")
    if not m:
        raise ParameterError(f"--jitter {text!r}: expected METRESm,DEGREESdeg such as 0.2m,15deg")
    try:
        t, r = float(m.group(1)), float(m.group(2))
    except ValueError:
        raise ParameterError(f"--jitter {text!r}: expected METRESm,DEGREESdeg such as 0.2m,15deg") from None
    if not (np.isfinite(t) and np.isfinite(r) and t >= 0 and 0 <= r <= 180):
        raise ParameterError(f"--jitter {text!r}: expected a translation >= 0 m and a rotation in [0, 180] deg")
    return Jitter(t, float(np.radians(r)))


def check_jitter_in_scene(jitter: Jitter, spec, text: str) -> None:
    """Refuse a translation bound larger than the scene: no move longer than the diagonal of its
    camera volume stays inside it (and a path check along it would cost memory without bound)."""
    cam = getattr(spec, "camera", None)
    if cam is None:
        return
    ext = np.abs(np.subtract(cam.volume_max, cam.volume_min, dtype=np.float64))
    diag = float(np.linalg.norm(ext))
    if jitter.max_translation > diag:
        raise ParameterError(f"--jitter {text}: {jitter.max_translation:g} m is larger than the scene, whose camera "
                             f"volume is {' x '.join(f'{v:.2f}' for v in ext)} m ({diag:.2f} m across); expected "
                             f"at most {diag:.2f} m (a hand-held perturbation is usually 0.05-0.5 m)")


def perturbation(jitter: Jitter, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random (R_delta (3, 3), t_delta (3,)) within the bounds (see the module docstring)."""
    d = rng.normal(size=3)
    d /= np.linalg.norm(d) + 1e-300
    t = d * jitter.max_translation * rng.uniform() ** (1.0 / 3.0)  # uniform in the ball
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis) + 1e-300
    R = axis_angle_to_rotation(axis * jitter.max_rotation * rng.uniform())
    return R, t


def perturb(T_world_cam: np.ndarray, R_delta: np.ndarray, t_delta: np.ndarray) -> np.ndarray:
    """The pose turned by R_delta about its own centre (world axes) and moved by t_delta (world)."""
    T = np.array(T_world_cam, np.float64)
    T[:3, :3] = R_delta @ T[:3, :3]
    T[:3, 3] = T[:3, 3] + t_delta
    return T


def path_is_free(free, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the segment a -> b keeps MIN_CLEARANCE (or the clearance at a, if less) from surfaces.
    A segment longer than the free-space grid leaves it, so is not free (checked without sampling it)."""
    length = float(np.linalg.norm(b - a))
    span = float(np.linalg.norm(np.asarray(np.shape(free.clearance)) * free.pitch))
    if not np.isfinite(length) or length > span:
        return False
    n = max(2, int(np.ceil(length / (0.25 * free.pitch))) + 1)
    pts = a[None] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None]
    c = free.clearance_at(pts)
    need = min(MIN_CLEARANCE, 0.999 * float(c[0]))
    return bool(np.all(c[1:] >= need)) and need > 0


def any_free_draw(free, T_rec: np.ndarray, jitter: Jitter, rng: np.random.Generator) -> bool:
    """Whether one of MAX_DRAWS perturbations of T_rec keeps a free path (draw_view's first test)."""
    for _ in range(MAX_DRAWS):
        _, t = perturbation(jitter, rng)
        if path_is_free(free, T_rec[:3, 3], T_rec[:3, 3] + t):
            return True
    return False


def expand_copies(replay: Replay, copies: int, keep_test: bool = True) -> tuple[Replay, dict]:
    """K copies of every sequence: copy c (0-based) of sequence s becomes sequence c * N + s, where N
    is the largest sequence number; its split is the source sequence's when keep_test, else train.
    Returns (replay, {new: (s, c)})."""
    if copies < 1:
        raise ParameterError(f"--copies {copies}: expected a positive integer")
    n = max(replay.sequences)
    out, sources = Replay(alignment=replay.alignment), {}
    for c in range(copies):
        for s in sorted(replay.sequences):
            k = c * n + s
            t = replay.sequences[s]
            out.sequences[k] = Trajectory(t.T_world_cam.copy(), t.timestamps, t.source)
            sources[k] = (s, c)
            if keep_test and s in replay.test:
                out.test.append(k)
    return out, sources


def unobserved_share(depth: np.ndarray) -> float:
    return float(np.mean(depth <= 0))


def mark_unobserved(flags: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """flags with FLAG_UNOBSERVED set where the twin shows no surface (depth 0)."""
    return np.where(depth <= 0, flags | np.uint8(FLAG_UNOBSERVED), flags).astype(np.uint8)


def draw_view(render, T_rec: np.ndarray, T_rec_prev: np.ndarray, jitter: Jitter, free, max_unobserved: float | None,
              rng: np.random.Generator):
    """Render a jittered view of recorded pose T_rec.

    render: (T_world_cam) -> (rgb, depth, flags); max_unobserved: None when every pixel counts as
    observed (not a twin). Returns (T, T_prev, rgb, depth, flags, draws) where T_prev is the recorded
    previous pose moved by the same perturbation (motion blur follows the recorded motion) and
    draws = 0 when no draw passed and the recorded pose was used.
    """
    for k in range(1, MAX_DRAWS + 1):
        R, t = perturbation(jitter, rng)
        T = perturb(T_rec, R, t)
        if not path_is_free(free, T_rec[:3, 3], T[:3, 3]):
            continue
        rgb, depth, flags = render(T)
        if max_unobserved is not None and unobserved_share(depth) > max_unobserved:
            continue
        T_prev = perturb(T_rec_prev, R, t + (R - np.eye(3)) @ (T_rec_prev[:3, 3] - T_rec[:3, 3]))
        return T, T_prev, rgb, depth, flags, k
    rgb, depth, flags = render(T_rec)
    return np.array(T_rec, np.float64), np.array(T_rec_prev, np.float64), rgb, depth, flags, 0
