"""kinect_v1's appearance hole term: where a real Kinect v1 loses depth for reasons the geometric
mechanisms (IR shadow, correlation window at edges, grazing angles, range) do not cover, as a probit
model of per-pixel features that a renderer knows (`simloc calibrate --recording` fits it).

A pixel is a hole when  eta(x) + noise * g(x) > 0,  eta = sum_k coef_k f_k(x) (the first coefficient
is the intercept), g a unit Gaussian field correlated over `cell_px` pixels (real holes are blobs, not
salt). With noise = 1 the chance of a hole is Phi(eta), a probit model; a smaller noise makes the
holes follow the features more closely (noise = 0: deterministic), the intercept then sets the rate.

Features (HOLE_FEATURES), each from the ideal depth, the ideal colour of the depth camera's view
(a twin's colour is the recording's own, fused) and the incidence angle:

- ``depth``: z - 2 (m); the IR return weakens with range (inverse square).
- ``dark``: 1 - Y, Y the Rec. 601 luma of the colour in [0, 1]; dark surfaces often absorb the
  830 nm pattern too (the visible colour is a proxy for the IR reflectance, not a measure of it).
- ``saturation``: (max - min) / max of R, G, B: saturated colours reflect a narrow band, often not
  the near infrared.
- ``highlight``: how much brighter a pixel is than its surroundings (Y less its Gaussian blur of
  sigma 8 px, positive part): specular highlights, where the pattern is mirrored away.
- ``edge``: exp(-d / 2), d the distance (px) to a depth discontinuity (a neighbour jump above 5 % of
  the depth).
- ``grazing``: 1 - cos(theta), theta the incidence angle.
- ``shadow``: 1 where the IR projector (`baseline_m` to the right) cannot see the surface, from the
  ideal depth (kinect_v1's ``shadows`` geometry), else 0: as a feature its weight says how often the
  real sensor actually loses such a pixel.
- ``unobserved``: exp(-d / 4), d the distance (px) to a pixel with no surface: for a twin, where the
  fused recording had no depth, its neighbourhood is where the real sensor struggled.
- ``border``: r^2, r the distance from the image centre (1 at the middle of each side): the
  projector's pattern and the IR camera's lens are weaker off axis.
- ``roughness``: sd of the depth in a 5 x 5 window (small structures, clutter).
- ``surface``: Phi^-1 of the hole frequency of the pixel's surface voxel in a twin's hole map
  (simloc.sensors.hole_map: how often the real sensor lost that surface in the frames the twin was
  fused from), clipped to [-3, 3]; with coefficient 1 and no other term it is the map's own rate.
"""

from __future__ import annotations

import cv2
import numpy as np

HOLE_FEATURES = ("depth", "dark", "saturation", "highlight", "edge", "grazing", "shadow", "unobserved", "border",
                 "roughness", "surface")
COLOUR_FEATURES = ("dark", "saturation", "highlight")
EDGE_JUMP_REL = 0.05  # a neighbour jump above 5 % of the depth is a depth discontinuity


def depth_discontinuities(z: np.ndarray) -> np.ndarray:
    """(H, W) bool: both pixels of every 4-neighbour pair with depth whose jump exceeds EDGE_JUMP_REL
    of the larger depth (also simloc.sensors.residual's depth edges)."""
    jump = np.zeros(z.shape, bool)
    for axis in (0, 1):
        a = z[1:] if axis == 0 else z[:, 1:]
        b = z[:-1] if axis == 0 else z[:, :-1]
        j = (np.abs(a - b) > EDGE_JUMP_REL * np.maximum(a, b)) & (a > 0) & (b > 0)
        if axis == 0:
            jump[1:] |= j
            jump[:-1] |= j
        else:
            jump[:, 1:] |= j
            jump[:, :-1] |= j
    return jump


def _distance_to(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32 distance (px) to the nearest True pixel of mask (large where there is none)."""
    if not mask.any():
        return np.full(mask.shape, 1e4, np.float32)
    return cv2.distanceTransform((~mask).view(np.uint8), cv2.DIST_L2, 3)


def _colour_feature(name: str, rgb: np.ndarray) -> np.ndarray:
    f = np.asarray(rgb, np.float32) * np.float32(1.0 / 255.0)
    if name == "saturation":
        mx, mn = f.max(-1), f.min(-1)
        return np.divide(mx - mn, mx, out=np.zeros_like(mx), where=mx > 1e-3)
    Y = f[..., 0] * np.float32(0.299) + f[..., 1] * np.float32(0.587) + f[..., 2] * np.float32(0.114)
    if name == "dark":
        return 1.0 - Y
    return np.maximum(Y - cv2.GaussianBlur(Y, (0, 0), 8.0), 0.0)  # highlight


def hole_features(depth_m: np.ndarray, rgb: np.ndarray | None, cos_t: np.ndarray | None,
                  names: tuple[str, ...], surface: np.ndarray | None = None,
                  shadow: np.ndarray | None = None) -> np.ndarray:
    """(len(names), H, W) float32 features `names` (from HOLE_FEATURES).

    depth_m: (H, W) float32 ideal depth, metres, 0 = no surface; rgb: (H, W, 3) uint8 ideal colour of
    the depth camera's view (needed only for COLOUR_FEATURES); cos_t: (H, W) cos of the incidence angle
    (for ``grazing``); surface: (H, W) hole frequency from a hole map (for ``surface``); shadow: (H, W)
    bool IR-shadow mask (for ``shadow``).
    """
    z = np.asarray(depth_m, np.float32)
    h, w = z.shape
    out = np.empty((len(names), h, w), np.float32)
    for k, name in enumerate(names):
        if name in COLOUR_FEATURES:
            if rgb is None:
                raise ValueError(f"kinect_v1: hole feature {name!r} needs the ideal colour image of the depth "
                                 f"camera's view")
            out[k] = _colour_feature(name, rgb)
        elif name == "depth":
            out[k] = z - np.float32(2.0)
        elif name == "edge":
            out[k] = np.exp(-_distance_to(depth_discontinuities(z)) / np.float32(2.0))
        elif name == "grazing":
            if cos_t is None:
                raise ValueError("kinect_v1: hole feature 'grazing' needs the incidence angle")
            out[k] = 1.0 - cos_t
        elif name == "shadow":
            if shadow is None:
                raise ValueError("kinect_v1: hole feature 'shadow' needs the IR-shadow mask")
            out[k] = shadow
        elif name == "surface":
            if surface is None:
                raise ValueError("kinect_v1: hole feature 'surface' needs a hole map (hole_map) and the pose")
            from scipy.special import ndtri  # scipy.special is imported only where it is needed

            out[k] = np.clip(ndtri(np.clip(surface, 1e-3, 1 - 1e-3)), -3.0, 3.0)
        elif name == "unobserved":
            out[k] = np.exp(-_distance_to(z <= 0) / np.float32(4.0))
        elif name == "border":
            v, u = np.mgrid[0:h, 0:w].astype(np.float32)
            out[k] = ((u - w / 2) / (w / 2)) ** 2 + ((v - h / 2) / (h / 2)) ** 2
        elif name == "roughness":
            m = cv2.blur(z, (5, 5))
            s = cv2.blur(z * z, (5, 5))
            out[k] = np.sqrt(np.maximum(s - m * m, 0.0))
        else:
            raise ValueError(f"kinect_v1: unknown hole feature {name!r}; known: {', '.join(HOLE_FEATURES)}")
    return out


def hole_index(features: np.ndarray, coef: tuple[float, ...]) -> np.ndarray:
    """(H, W) float32 eta = coef[0] + sum_k coef[k + 1] features[k]."""
    eta = np.full(features.shape[1:], np.float32(coef[0]), np.float32)
    for k in range(features.shape[0]):
        eta += np.float32(coef[k + 1]) * features[k]
    return eta



def fit_probit(X: np.ndarray, y: np.ndarray, l2: float = 1e-4, iters: int = 50) -> np.ndarray:
    """Maximum-likelihood probit coefficients (intercept first) of y (N,) bool on X (N, K) float:
    P(y) = Phi(b0 + X b), by Newton's method with a line search and a small ridge `l2` (per sample)
    on the slopes, so that a feature that never varies keeps a finite coefficient."""
    from scipy.special import log_ndtr, ndtri  # scipy.special is imported only where it is needed

    X = np.asarray(X, np.float64)
    y = np.asarray(y, bool)
    if X.ndim != 2 or X.shape[0] != y.shape[0]:
        raise ValueError(f"fit_probit: X must be (N, K) and y (N,), got {X.shape} and {y.shape}")
    A = np.concatenate([np.ones((X.shape[0], 1)), X], 1)
    ridge = np.full(A.shape[1], l2 * A.shape[0])
    ridge[0] = 0.0
    b = np.zeros(A.shape[1])
    rate = float(y.mean()) if y.size else 0.5
    b[0] = float(ndtri(np.clip(rate, 1e-4, 1 - 1e-4)))
    sign = np.where(y, 1.0, -1.0)

    def nll(c):
        return -float(np.sum(log_ndtr(sign * (A @ c)))) + 0.5 * float(np.sum(ridge * c * c))

    cur = nll(b)
    for _ in range(iters):
        q = sign * (A @ b)
        lam = np.exp(-0.5 * q * q - log_ndtr(q)) / np.sqrt(2 * np.pi)  # phi(q) / Phi(q), stably
        grad = A.T @ (sign * lam) - ridge * b
        hess = (A * (lam * (lam + q))[:, None]).T @ A + np.diag(ridge)
        step = np.linalg.solve(hess, grad)
        t, new = 1.0, np.inf
        while t > 1e-4:
            new = nll(b + t * step)
            if new <= cur:
                break
            t *= 0.5
        if new > cur:
            break
        done = cur - new < 1e-10 * max(1.0, abs(cur))
        b, cur = b + t * step, new
        if done:
            break
    return b
