"""Statistics of a depth sensor against a reference surface at the same pose (`simloc calibrate
--recording`): per-pixel residual, its depth-binned bias and robust spread, its spatial structure
(variogram), holes by cause, quantisation step and hole-mask overlap.

Every function takes arrays: `depth` (H, W) float32 metres, 0 = invalid, from the sensor (real or
simulated) and `ref` (H, W) float32 metres, 0 = no surface, the reference's ideal depth at the
same pose (a twin drawn with the ideal sensor). Statistics count only pixels where the reference
has a surface ("covered") and that lie left of the dead right-hand band (`valid_region`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from simloc.sensors.hole_model import EDGE_JUMP_REL, depth_discontinuities
from simloc.sensors.kinect_v1 import incidence_cos

DEPTH_BINS = tuple((0.5 + 0.5 * i, 1.0 + 0.5 * i) for i in range(6))  # 0.5-3.5 m in 0.5 m bins
ANGLE_BINS = ((0, 30), (30, 50), (50, 65), (65, 75), (75, 90))  # incidence angle, degrees
LUMA_BINS = ((0.0, 0.15), (0.15, 0.3), (0.3, 0.5), (0.5, 0.75), (0.75, 1.0))  # reference colour's Rec. 601 luma
VARIOGRAM_LAGS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96)  # px
OUTLIER_M = 0.10  # residuals beyond this are the twin's mistakes (missing or extra surface), not noise
STEP_DEPTHS = (1.0, 1.5, 2.0, 2.6, 3.2)
EDGE_RADIUS = 3  # px either side of a discontinuity
SHADOW_REACH = 12  # px left of a foreground edge that count as its IR-shadow side


def robust_sd(x: np.ndarray) -> float:
    """IQR / 1.349: the standard deviation of a Gaussian with the same interquartile range."""
    if x.size < 20:
        return float("nan")
    q1, q3 = np.percentile(x, [25, 75])
    return float((q3 - q1) / 1.349)


def valid_region(shape: tuple[int, int], right_columns: int = 8) -> np.ndarray:
    """(H, W) bool: every pixel but the `right_columns` right-most (always 0 in 7-Scenes depth)."""
    m = np.ones(shape, bool)
    if right_columns:
        m[:, -right_columns:] = False
    return m


def depth_edges(ref: np.ndarray, radius: int = EDGE_RADIUS) -> np.ndarray:
    """(H, W) bool: covered pixels within `radius` px of a depth discontinuity of the reference
    (a neighbour jump above EDGE_JUMP_REL of the depth, or a covered/uncovered border)."""
    jump = depth_discontinuities(ref)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(jump.view(np.uint8), k).view(bool) & (ref > 0)


def shadow_sides(ref: np.ndarray, reach: int = SHADOW_REACH) -> tuple[np.ndarray, np.ndarray]:
    """(shadow, lit): background pixels within `reach` px left (shadow) or right (lit) of a
    foreground edge, i.e. with a nearer surface (by more than EDGE_JUMP_REL) that close on that
    side along the row. The IR projector sits to the right (+x) of the camera, so its shadows fall
    on the left of foreground objects; the right side is the control."""
    z = np.where(ref > 0, ref, np.float32(np.inf)).astype(np.float32)
    near_right = np.full(z.shape, np.inf, np.float32)
    near_left = np.full(z.shape, np.inf, np.float32)
    for d in range(1, reach + 1):
        np.minimum(near_right[:, :-d], z[:, d:], out=near_right[:, :-d])
        np.minimum(near_left[:, d:], z[:, :-d], out=near_left[:, d:])
    thr = z * np.float32(1.0 - EDGE_JUMP_REL)
    covered = ref > 0
    return covered & (near_right < thr), covered & (near_left < thr)


def residual(depth: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(H, W) float32 depth - ref on pixels valid in both, NaN elsewhere and beyond OUTLIER_M."""
    r = np.where((depth > 0) & (ref > 0), depth - ref, np.nan).astype(np.float32)
    r[np.abs(r) > OUTLIER_M] = np.nan
    return r


def remove_plane(r: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The residual in inverse depth (r / ref^2, 1/m: what a disparity error makes) with its
    per-frame least-squares plane in (u, v) removed (a pose error's first-order trace)."""
    e = r / np.maximum(ref, np.float32(1e-3)) ** 2
    ok = np.isfinite(e)
    if ok.sum() < 50:
        return np.full_like(e, np.nan)
    v, u = np.nonzero(ok)
    A = np.stack([np.ones(u.size), u / 640.0, v / 480.0], 1)
    coef, *_ = np.linalg.lstsq(A, e[ok].astype(np.float64), rcond=None)
    out = np.full_like(e, np.nan)
    out[ok] = e[ok] - (A @ coef).astype(np.float32)
    return out


def trimmed_var(x: np.ndarray, cut: float = 1.0) -> float:
    """Variance of x without its `cut` % lowest and highest values. Not the IQR: residuals of a
    quantising sensor take few levels, and an IQR of them jumps between multiples of the step."""
    lo, hi = np.percentile(x, [cut, 100.0 - cut])
    return float(np.var(x[(x >= lo) & (x <= hi)]))


def semivariogram(e: np.ndarray, lags=VARIOGRAM_LAGS) -> np.ndarray:
    """Semivariogram of an (H, W) field with NaN gaps: for each lag h (px, along rows and columns
    pooled), gamma(h) = trimmed_var(e(x + h) - e(x)) / 2 (1 % cut at each end). Returns (len(lags),)."""
    out = []
    for h in lags:
        d = np.concatenate([(e[:, h:] - e[:, :-h]).ravel(), (e[h:] - e[:-h]).ravel()])
        d = d[np.isfinite(d)]
        out.append(0.5 * trimmed_var(d) if d.size >= 20 else np.nan)
    return np.asarray(out, np.float64)


def fit_variogram(lags, gamma) -> dict:
    """Fit gamma(h) = nugget + sill (1 - exp(-(h / L)^2)) (a Gaussian-correlated field plus
    short-range noise) by least squares over a grid of L. Returns nugget and sill as standard
    deviations (sqrt) and L in px: the correlation length (correlation 1/e at lag L)."""
    lags = np.asarray(lags, np.float64)
    gamma = np.asarray(gamma, np.float64)
    ok = np.isfinite(gamma)
    lags, gamma = lags[ok], gamma[ok]
    best = None
    for L in np.geomspace(2.0, 400.0, 120):
        A = np.stack([np.ones_like(lags), 1.0 - np.exp(-((lags / L) ** 2))], 1)
        coef, *_ = np.linalg.lstsq(A / gamma[:, None], np.ones_like(gamma), rcond=None)  # relative error
        coef = np.maximum(coef, 0.0)
        err = float(np.sum((A @ coef / gamma - 1.0) ** 2))
        if best is None or err < best[0]:
            best = (err, L, coef)
    if best is None:
        return {"nugget_sd": float("nan"), "sill_sd": float("nan"), "length_px": float("nan")}
    _, L, (nug, sill) = best
    return {"nugget_sd": float(np.sqrt(nug)), "sill_sd": float(np.sqrt(sill)), "length_px": float(L)}


def quantisation_step(values: np.ndarray, z: float, half_width: float = 0.1) -> float:
    """Median spacing between neighbouring distinct depths within z +- half_width, metres."""
    vals = np.unique(values[(values > z - half_width) & (values < z + half_width)])
    if vals.size < 3:
        return float("nan")
    return float(np.median(np.diff(vals)))


@dataclass
class FrameMasks:
    """Per-frame pixel classes, from the reference alone (the same for real and simulated)."""

    covered: np.ndarray
    depth_bin: np.ndarray  # (H, W) int8, -1 outside DEPTH_BINS
    angle_bin: np.ndarray  # (H, W) int8
    edge: np.ndarray
    shadow: np.ndarray
    lit: np.ndarray
    luma_bin: np.ndarray | None = None  # (H, W) int8 by LUMA_BINS when the reference has a colour


def frame_masks(ref: np.ndarray, K: np.ndarray, right_columns: int = 8, rgb: np.ndarray | None = None) -> FrameMasks:
    covered = (ref > 0) & valid_region(ref.shape, right_columns)
    db = np.full(ref.shape, -1, np.int8)
    for i, (lo, hi) in enumerate(DEPTH_BINS):
        db[covered & (ref >= lo) & (ref < hi)] = i
    ang = np.degrees(np.arccos(np.clip(incidence_cos(ref, K), 0.0, 1.0)))
    ab = np.full(ref.shape, -1, np.int8)
    for i, (lo, hi) in enumerate(ANGLE_BINS):
        ab[covered & (ang >= lo) & (ang < hi)] = i
    shadow, lit = shadow_sides(ref)
    lb = None
    if rgb is not None:
        f = np.asarray(rgb, np.float32) / 255.0
        y = 0.299 * f[..., 0] + 0.587 * f[..., 1] + 0.114 * f[..., 2]
        lb = np.full(ref.shape, -1, np.int8)
        for i, (lo, hi) in enumerate(LUMA_BINS):
            lb[covered & (y >= lo) & ((y < hi) | (hi >= 1.0))] = i
    return FrameMasks(covered, db, ab, depth_edges(ref) & covered, shadow & covered, lit & covered, lb)


class Accumulator:
    """Pools one sensor's statistics over frames (see `summary` for what it reports)."""

    def __init__(self):
        self.res = [[] for _ in DEPTH_BINS]
        self.res_angle = [[] for _ in ANGLE_BINS]  # residuals in DEPTH_BINS by incidence angle
        self.counts = {}  # class -> [holes, pixels]
        self.gammas, self.gamma_bins = [], []
        self.values = []
        self.iou = []
        self.frame_holes = []  # (holes, covered pixels) of each frame

    def _count(self, key, holes: np.ndarray, mask: np.ndarray) -> tuple[int, int]:
        """Adds this frame's (holes, pixels) in `mask` to `key`'s totals and returns them."""
        h, n = int((holes & mask).sum()), int(mask.sum())
        c = self.counts.setdefault(key, [0, 0])
        c[0] += h
        c[1] += n
        return h, n

    def add(self, depth: np.ndarray, ref: np.ndarray, m: FrameMasks, holes_other: np.ndarray | None = None,
            variogram: bool = True, dither: np.random.Generator | None = None) -> None:
        """One frame. holes_other: the other sensor's hole mask (for the IoU); dither: adds a uniform
        +-0.5 mm to the residual, undoing the millimetre rounding of both depth PNGs so that the
        IQR of integer residuals does not jump between whole millimetres."""
        holes = (depth <= 0) & m.covered
        r = residual(depth, ref)
        if dither is not None:
            r += dither.uniform(-5e-4, 5e-4, r.shape).astype(np.float32)
        finite = np.isfinite(r)
        for i in range(len(DEPTH_BINS)):
            self.res[i].append(r[(m.depth_bin == i) & finite])
            self._count(("depth", i), holes, m.depth_bin == i)
        in_bins = (m.depth_bin >= 0) & finite
        for i in range(len(ANGLE_BINS)):
            self._count(("angle", i), holes, m.angle_bin == i)
            self.res_angle[i].append(r[in_bins & (m.angle_bin == i)])
        self.frame_holes.append(self._count("all", holes, m.covered))
        self._count("edge", holes, m.edge)
        self._count("off_edge", holes, m.covered & ~m.edge)
        self._count("shadow", holes, m.shadow)
        self._count("lit", holes, m.lit)
        if m.luma_bin is not None:
            for i in range(len(LUMA_BINS)):
                self._count(("luma", i), holes, m.luma_bin == i)
        if variogram:
            r[~m.covered] = np.nan
            self.gammas.append(semivariogram(remove_plane(r, ref)))
        self.values.append(depth[m.covered & (depth > 0)][::7])
        if holes_other is not None:
            a, b = holes, holes_other & m.covered
            union = int((a | b).sum())
            self.iou.append(int((a & b).sum()) / union if union else float("nan"))

    def rate(self, key) -> float:
        h, n = self.counts.get(key, (0, 0))
        return h / n if n else float("nan")

    def summary(self) -> dict:
        """bias_mm / sd_mm per depth bin (median and IQR/1.349 of the residual), sd_mm_angle the same
        spread per incidence angle (pixels in DEPTH_BINS), hole rates (share of
        covered pixels with no depth) overall, per depth bin, per incidence angle, per luma of the
        reference's colour (NaN without one), within
        EDGE_RADIUS px of a discontinuity and away from one, on the shadow and the lit side;
        variogram of the plane-removed inverse-depth residual and its fit; quantisation steps;
        mean hole-mask IoU against the other sensor when given."""
        out = {"bias_mm": [], "sd_mm": [], "pixels": []}
        for i in range(len(DEPTH_BINS)):
            x = np.concatenate(self.res[i]) if self.res[i] else np.zeros(0)
            out["bias_mm"].append(1e3 * float(np.median(x)) if x.size >= 20 else float("nan"))
            out["sd_mm"].append(1e3 * robust_sd(x))
            out["pixels"].append(int(x.size))
        x_angle = [np.concatenate(x) if x else np.zeros(0) for x in self.res_angle]
        out["sd_mm_angle"] = [1e3 * robust_sd(x) for x in x_angle]
        out["pixels_angle"] = [int(x.size) for x in x_angle]
        out["hole_rate"] = self.rate("all")
        out["hole_rate_depth"] = [self.rate(("depth", i)) for i in range(len(DEPTH_BINS))]
        out["hole_rate_angle"] = [self.rate(("angle", i)) for i in range(len(ANGLE_BINS))]
        out["hole_rate_luma"] = [self.rate(("luma", i)) for i in range(len(LUMA_BINS))]
        for k in ("edge", "off_edge", "shadow", "lit"):
            out[f"hole_rate_{k}"] = self.rate(k)
        g = np.nanmedian(np.stack(self.gammas), axis=0) if self.gammas else np.full(len(VARIOGRAM_LAGS), np.nan)
        out["variogram_lags_px"] = list(VARIOGRAM_LAGS)
        out["variogram"] = g.tolist()
        out["variogram_fit"] = fit_variogram(VARIOGRAM_LAGS, g)
        vals = np.concatenate(self.values) if self.values else np.zeros(0)
        out["quantisation_step_mm"] = {f"{z:g}": 1e3 * quantisation_step(vals, z) for z in STEP_DEPTHS}
        out["hole_iou"] = float(np.nanmean(self.iou)) if self.iou else float("nan")
        return out


BOOTSTRAP = 400  # resamples of the frames for the goals' intervals
BOOTSTRAP_STRIDE = 8  # every 8th residual of a frame and bin enters a resample's spread (correlated anyway)


def goal_intervals(real: Accumulator, models: dict[str, Accumulator], seed: int, n: int = BOOTSTRAP) -> dict:
    """95 % intervals of the calibration goals' measures over the frames, resampled with replacement
    (the same resamples for `real` and every model, which measured the same frames in the same
    order): per model, the robust-sd ratio model / real per depth bin, the hole-rate difference in
    points and the mean hole-mask IoU (NaN where it was measured without one), and the number of
    frames with residuals in each bin: a bin seen in a few frames has a wide interval."""
    k = len(real.frame_holes)
    for name, acc in models.items():
        if k != len(acc.frame_holes) or k == 0:
            raise ValueError(f"the real accumulator holds {k} frames and {name!r} {len(acc.frame_holes)}; "
                             f"need the same frames")
    draws = np.random.default_rng([seed, 8101]).integers(0, k, size=(n, k))
    frames_in_bin = [int(sum(x.size > 0 for x in real.res[i])) for i in range(len(DEPTH_BINS))]
    real_sd = _resampled_sd(real, draws)
    hr = np.asarray(real.frame_holes, float)
    real_rate = [hr[idx, 0].sum() / max(hr[idx, 1].sum(), 1) for idx in draws]
    out = {}
    for name, acc in models.items():
        sd = _resampled_sd(acc, draws)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.where(real_sd > 0, sd / real_sd, np.nan)
        hm = np.asarray(acc.frame_holes, float)
        diff = [100 * (hm[idx, 0].sum() / max(hm[idx, 1].sum(), 1) - r) for idx, r in zip(draws, real_rate)]
        iou = np.asarray(acc.iou, float) if len(acc.iou) == k else np.full(k, np.nan)
        out[name] = {"resamples": n, "frames": k, "frames_in_bin": frames_in_bin,
                     "sd_ratio": [_interval(ratios[:, i]) for i in range(len(DEPTH_BINS))],
                     "hole_rate_diff_points": _interval(diff),
                     "hole_iou": _interval([np.nanmean(iou[idx]) if np.isfinite(iou[idx]).any() else np.nan
                                            for idx in draws])}
    return out


def _resampled_sd(acc: Accumulator, draws: np.ndarray) -> np.ndarray:
    """(resamples, bins) robust sd of the residuals of each resample's frames (every
    BOOTSTRAP_STRIDE-th residual of a frame and bin)."""
    out = np.full((len(draws), len(DEPTH_BINS)), np.nan)
    for i in range(len(DEPTH_BINS)):
        x = [r[::BOOTSTRAP_STRIDE] for r in acc.res[i]]
        for j, idx in enumerate(draws):
            out[j, i] = robust_sd(np.concatenate([x[f] for f in idx]))
    return out


def _interval(values) -> list[float]:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return [float(x) for x in np.percentile(v, [2.5, 97.5])] if v.size else [float("nan")] * 2
