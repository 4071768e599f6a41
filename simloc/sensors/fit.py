"""Fit the kinect_v1 depth model to measured frames: a reference surface's ideal depth and the
real sensor's depth at the same poses (`simloc calibrate --recording`).

What is fitted, in this order, each on the frames given (none are held out here; the caller keeps
its evaluation frames apart):

1. the correlated distortion (`distortion_sd`, `distortion_length_px`): the real residual's
   variogram (inverse depth, per-frame plane removed) is fitted as a multiple of the model's own
   variogram (its per-pixel noise) plus a Gaussian-correlated field;
2. hole mechanisms (`edge_jump_px`, `edge_ragged_prob`, `grazing_max_deg`, shadows on/off) by
   coordinate search (the edge threshold and ragged edges jointly) for the largest hole-mask IoU
   whose hole rate stays within 1 point of the real one or below it (the dropout of step 3 adds
   holes, never removes them);
3. the appearance hole term (`hole_features`, `hole_coef`, `hole_noise`; simloc.sensors.hole_model)
   when the frames carry the reference's colour: a probit model of the real holes on the pixels the
   geometric mechanisms leave, then the blob field's noise (from APPEARANCE_NOISE) and the intercept
   that give the largest hole-mask IoU at a hole rate from the real one to APPEARANCE_RATE_SLACK
   above it (a pixel whose chance of being a real hole is p raises the IoU as a hole when p exceeds
   IoU / (1 + IoU), about 0.3 here, not 0.5: the overlap is best with slightly more holes than the
   real rate); tried with the geometric edge holes, shadows and grazing cut handed to the term in
   turn (APPEARANCE_BASES), the best IoU kept;
4. `dropout_rate` per depth bin, so that the hole rate of every bin matches the real one; kept
   when the other holes fall short of the real rate overall, or when it raises the IoU on the
   frames (dropout holes are random and overlap the real ones only by chance);
5. `noise_gain` per depth bin, so that the residual's robust sd of every bin matches the real one
   (the variance is taken as linear in the gain squared and corrected twice).

The distortion's sd is capped at DISTORTION_SHARE of the smallest real spread per bin (scaled
to inverse depth): the real residual's low frequencies also carry the reference's errors.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np

from simloc.sensors.hole_map import load_hole_map
from simloc.sensors.hole_model import HOLE_FEATURES, fit_probit, hole_features, hole_index
from simloc.sensors.kinect_v1 import (
    KinectV1Params,
    KinectV1Sensor,
    incidence_cos,
    shadow_mask,
    simulate,
    with_effects_off,
)
from simloc.sensors.noise import correlated_normal
from simloc.sensors.residual import (
    DEPTH_BINS,
    VARIOGRAM_LAGS,
    Accumulator,
    FrameMasks,
    frame_masks,
)
from simloc.sensors.scale import sensor_scale

BIN_CENTRES = tuple(0.5 * (lo + hi) for lo, hi in DEPTH_BINS)
HOLE_SEARCH = {
    "edge_jump_px": (1.5, 2.5, 4.0, 6.0, 9.0),
    "edge_ragged_prob": (0.0, 0.25, 0.5),
    "grazing_max_deg": (78.0, 82.0, 85.0, 88.0),
    "shadows": (True, False),
}
DISTORTION_SHARE = 0.7
APPEARANCE_NOISE = (1.0, 0.7, 0.5, 0.35, 0.25, 0.15, 0.0)  # blob-field sd against the probit index, searched
APPEARANCE_RATE_SLACK = 0.01  # hole-rate share above the real one the appearance intercept may add for IoU
APPEARANCE_SHIFTS = 6  # intercepts tried between the real hole rate and that plus the slack
APPEARANCE_PIXELS = 400_000  # pixels sampled (evenly over the fit frames) for the probit fit
APPEARANCE_BASES = ((), ("edges",), ("edges", "shadows"), ("edges", "shadows", "grazing"))  # handed to the term
FITTED = ("noise_gain_depths", "noise_gain", "distortion_sd", "distortion_length_px", "dropout_depths",
          "dropout_rate", "dropout_cell_px", "edge_jump_px", "edge_ragged_prob", "grazing_max_deg", "off",
          "hole_features", "hole_coef", "hole_noise", "hole_cell_px")


@dataclass
class Frame:
    """One measured view: `ref` the reference's ideal depth, `depth` the sensor's (float32 metres,
    0 = none), `K` (3, 3) depth intrinsics, `key` a seed component (e.g. sequence * 10^6 + frame),
    `rgb` (H, W, 3) uint8 the reference's colour in the depth camera's view, or None; `T_world_cam`
    (4, 4) its pose, or None (the appearance term's hole-map feature needs it)."""

    ref: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    key: int
    masks: FrameMasks | None = None
    rgb: np.ndarray | None = None
    T_world_cam: np.ndarray | None = None

    def m(self) -> FrameMasks:
        if self.masks is None:
            self.masks = frame_masks(self.ref, self.K, rgb=self.rgb)
        return self.masks


def simulate_mm(frame: Frame, params: KinectV1Params, seed: int, draw: int = 0) -> np.ndarray:
    """The model on the frame's reference at the sensor's native 640x480 grid (the reference
    replicated up to it, as `simloc degrade` does; simloc.sensors.scale), back at the frame's size,
    rounded to millimetres as depth PNGs store it."""
    h, w = frame.ref.shape
    scale = sensor_scale(KinectV1Sensor, w, h)
    rng = np.random.default_rng([seed, frame.key, draw])
    d = simulate(scale.to_native(frame.ref), scale.native_K(frame.K), params, rng,
                 rgb=scale.to_native(frame.rgb), T_world_cam=frame.T_world_cam)
    d = scale.depth_to_output(d)
    return (np.rint(d * 1000.0) / 1000.0).astype(np.float32)


def measure(frames: list[Frame], params: KinectV1Params | None, seed: int, variogram: bool = True,
            draw: int = 0, against: list[np.ndarray] | None = None) -> tuple[dict, list[np.ndarray]]:
    """Statistics of the model (params) or of the frames' own depth (params None) on `frames`;
    hole IoU against `against` (one depth map per frame) when given. Returns (summary, depths)."""
    acc, depths = accumulate(frames, params, seed, variogram, draw, against)
    return acc.summary(), depths


def accumulate(frames: list[Frame], params: KinectV1Params | None, seed: int, variogram: bool = True,
               draw: int = 0, against: list[np.ndarray] | None = None) -> tuple[Accumulator, list[np.ndarray]]:
    """What `measure` summarises: the Accumulator of the frames (per-frame residuals and holes), and the depths."""
    acc, depths = Accumulator(), []
    for i, f in enumerate(frames):
        d = f.depth if params is None else simulate_mm(f, params, seed, draw)
        other = None if against is None else against[i] <= 0
        acc.add(d, f.ref, f.m(), holes_other=other, variogram=variogram,
                dither=np.random.default_rng([seed, f.key, 99]))
        depths.append(d)
    return acc, depths


def _fit_distortion(real: dict, model: dict, quiet: dict, min_length: float = 12.0) -> tuple[float, float, float]:
    """(distortion_sd 1/m, length px, noise variance factor a): the real semivariogram is fitted as
    gamma_quiet(h) + a (gamma_model(h) - gamma_quiet(h)) + s^2 (1 - exp(-(h/L)^2)), where
    gamma_model is the default model's and gamma_quiet the model's without its random noise (what
    quantisation, edges and holes leave); least squares (coefficients clipped at 0) over a grid of
    L >= min_length (twice the noise cell: shorter correlations are the per-pixel noise's).
    Absolute, not relative, error: the model's noise is smooth within its cells, so its
    variogram is tiny at the shortest lags, and relative errors there would decide the fit."""
    lags = np.asarray(VARIOGRAM_LAGS, float)
    gr, gm, gq = (np.asarray(x["variogram"], float) for x in (real, model, quiet))
    ok = np.isfinite(gr) & np.isfinite(gm) & np.isfinite(gq)
    y, gn = gr[ok] - gq[ok], np.maximum(gm[ok] - gq[ok], 0.0)
    best = None
    for L in np.geomspace(min_length, 300.0, 50):
        A = np.stack([gn, 1.0 - np.exp(-((lags[ok] / L) ** 2))], 1)
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        coef = np.maximum(coef, 0.0)
        err = float(np.sum((A @ coef - y) ** 2))
        if best is None or err < best[0]:
            best = (err, L, coef)
    _, L, (a, s2) = best
    return float(np.sqrt(s2)), float(L), float(a)


def _with_holes(p: KinectV1Params, key: str, value) -> KinectV1Params:
    if key == "shadows":
        off = tuple(e for e in p.off if e != "shadows") + (() if value else ("shadows",))
        return replace(p, off=off)
    return replace(p, **{key: value})


def _hole_score(s: dict, real: dict) -> float:
    """IoU with the real holes, less a penalty for more holes than real beyond 1 point: the dropout
    adds holes later, but nothing removes surplus ones."""
    over = max(0.0, s["hole_rate"] - real["hole_rate"] - 0.01)
    return float(s["hole_iou"]) - 5.0 * over


def fit_kinect_v1(frames: list[Frame], seed: int = 0, base: KinectV1Params | None = None,
                  log=print) -> tuple[KinectV1Params, dict]:
    """Fit the calibrated terms of kinect_v1 to `frames` (see the module docstring).
    Returns (params, notes): notes hold the real statistics and the intermediate fits."""
    p = base or KinectV1Params()
    real, _ = measure(frames, None, seed)
    model, _ = measure(frames, p, seed)
    quiet, _ = measure(frames, with_effects_off(p, "noise"), seed)
    sd, L, a = _fit_distortion(real, model, quiet, 2.0 * p.noise_cell_px)
    # the residual's low frequencies also hold the reference's own errors (pose, fusion): the
    # distortion may take at most DISTORTION_SHARE of the real spread in any depth bin
    z2 = np.asarray(BIN_CENTRES) ** 2
    cap = DISTORTION_SHARE * float(np.nanmin(np.asarray(real["sd_mm"]) * 1e-3 / z2))
    sd_used = min(sd, cap) if np.isfinite(cap) else sd
    p = replace(p, distortion_sd=round(sd_used, 6), distortion_length_px=round(L, 1))
    log(f"fit: distortion sd {sd * 1e3:.3f}e-3 /m from the variogram, {sd_used * 1e3:.3f}e-3 used, "
        f"length {L:.0f} px (noise variance x{a:.2f})")

    # holes: coordinate search on every other frame (all of a few), the dropout switched off
    sub = frames if len(frames) <= 8 else frames[::2]
    real_sub, _ = measure(sub, None, seed, variogram=False)
    real_holes = [f.depth for f in sub]
    q = with_effects_off(p, "dropout")
    best = _hole_score(measure(sub, q, seed, variogram=False, against=real_holes)[0], real_sub)
    groups = [("edge_jump_px", "edge_ragged_prob"), ("grazing_max_deg",), ("shadows",)]
    for _ in range(2):
        for keys in groups:  # the edge threshold and the ragged edge trade off: searched jointly
            for values in itertools.product(*(HOLE_SEARCH[k] for k in keys)):
                cand = q
                for key, v in zip(keys, values):
                    cand = _with_holes(cand, key, v)
                if cand == q:
                    continue
                score = _hole_score(measure(sub, cand, seed, variogram=False, against=real_holes)[0], real_sub)
                if score > best + 1e-4:
                    best, q = score, cand
    p = replace(q, off=tuple(e for e in q.off if e != "dropout"))
    log(f"fit: holes edge_jump_px {p.edge_jump_px}, edge_ragged_prob {p.edge_ragged_prob}, "
        f"grazing_max_deg {p.grazing_max_deg}, shadows {'off' if 'shadows' in p.off else 'on'} "
        f"(IoU {best:.3f} before dropout)")

    native = tuple(reversed(KinectV1Sensor.native_size))
    if frames and all(f.rgb is not None and f.ref.shape == native for f in frames):
        p, notes_app = fit_appearance(frames, p, seed, log=log)
    else:  # its pixel-sized features are defined on the native grid
        notes_app = {"skipped": "the frames carry no reference colour or are not at the native 640 x 480"}

    # dropout per depth bin: fill the hole rate of each bin up to the real one
    rates = np.zeros(len(DEPTH_BINS))
    for _ in range(2):
        s, _ = measure(frames, replace(p, dropout_depths=BIN_CENTRES, dropout_rate=tuple(rates)), seed,
                       variogram=False)
        r_real, r_sim = np.asarray(real["hole_rate_depth"]), np.asarray(s["hole_rate_depth"])
        ok = np.isfinite(r_real) & np.isfinite(r_sim)
        add = np.where(ok, (r_real - r_sim) / np.maximum(1.0 - r_sim, 1e-6), 0.0)
        rates = np.clip(rates + add * (1.0 - rates), 0.0, 0.9)
    with_dropout = replace(p, dropout_depths=BIN_CENTRES, dropout_rate=tuple(round(float(x), 4) for x in rates))
    keep, dropout_choice = keep_dropout(frames, p, with_dropout, seed, real["hole_rate"])
    if keep:
        p = with_dropout
        log("fit: dropout " + ", ".join(f"{z:g} m {100 * r:.1f} %" for z, r in zip(BIN_CENTRES, rates)))
    else:
        log(f"fit: no dropout (hole rate {100 * dropout_choice['rate_without']:.1f} % without it, real "
            f"{100 * real['hole_rate']:.1f} %; IoU {dropout_choice['iou_without']:.3f} without it, "
            f"{dropout_choice['iou_with']:.3f} with the per-bin fill)")

    # noise gain per bin: the variance is taken as V0 + g^2 N (V0: quantisation and distortion,
    # measured at gain 0; N from gain 1), solved for the real variance, then corrected twice
    target = np.asarray(real["sd_mm"], float)

    def sd_at(gains) -> np.ndarray:
        q = replace(p, noise_gain_depths=BIN_CENTRES, noise_gain=tuple(float(x) for x in gains))
        return np.asarray(measure(frames, q, seed, variogram=False)[0]["sd_mm"], float)

    s0, s1 = sd_at(np.zeros(len(DEPTH_BINS))), sd_at(np.ones(len(DEPTH_BINS)))
    N = np.maximum(s1**2 - s0**2, 1e-6)
    g2 = np.maximum(target**2 - s0**2, 0.0) / N
    history = []
    for _ in range(3):
        g = np.sqrt(np.clip(np.nan_to_num(g2, nan=1.0), 0.0, 100.0))
        sim = sd_at(g)
        history.append((g, sim))
        g2 = g**2 + (target**2 - sim**2) / N
    errs = [np.nanmax(np.abs(sim / target - 1.0)) for _, sim in history]
    g = history[int(np.argmin(errs))][0]
    p = replace(p, noise_gain_depths=BIN_CENTRES, noise_gain=tuple(round(float(x), 4) for x in g))
    log("fit: noise gain " + ", ".join(f"{z:g} m x{x:.2f}" for z, x in zip(BIN_CENTRES, g)))
    return p, {"real_fit_frames": real, "noise_variance_factor": a, "hole_score": best,
               "distortion_sd_variogram": sd, "distortion_sd_cap": cap, "appearance": notes_app,
               "dropout": dropout_choice}


def keep_dropout(frames: list[Frame], without: KinectV1Params, with_dropout: KinectV1Params, seed: int,
                 real_rate: float) -> tuple[bool, dict]:
    """Whether the per-bin dropout fill is kept (step 4): when the other holes fall short of the real
    hole rate `real_rate` on `frames`, or when the fill raises the hole-mask IoU there. Dropout holes
    fall at random, so they overlap the real ones only by chance: where the other holes already
    reach the real rate (the appearance intercept may add APPEARANCE_RATE_SLACK for overlap), the
    fill trades overlap for a per-bin rate. Returns (keep, the measurements it was decided on)."""
    real_holes = [f.depth for f in frames]
    on = measure(frames, with_dropout, seed, variogram=False, against=real_holes)[0]
    off = measure(frames, without, seed, variogram=False, against=real_holes)[0]
    keep = off["hole_rate"] < real_rate or on["hole_iou"] > off["hole_iou"]
    return bool(keep), {"iou_with": on["hole_iou"], "iou_without": off["hole_iou"], "rate_with": on["hole_rate"],
                        "rate_without": off["hole_rate"], "real_rate": real_rate, "kept": bool(keep)}


def _frame_features(f: Frame, names: tuple[str, ...], p: KinectV1Params) -> np.ndarray:
    surface = None
    if "surface" in names:
        surface = load_hole_map(p.hole_map).frequency(f.ref, f.K, f.T_world_cam)
    shadow = shadow_mask(f.ref, float(f.K[0, 0]), p.baseline_m)
    return hole_features(f.ref, f.rgb, incidence_cos(f.ref, f.K), names, surface, shadow)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int((a | b).sum())
    return int((a & b).sum()) / union if union else float("nan")


def fit_appearance(frames: list[Frame], p: KinectV1Params, seed: int, names: tuple[str, ...] | None = None,
                   log=print) -> tuple[KinectV1Params, dict]:
    """Fit the appearance hole term on top of `p`'s other holes (see the module docstring, step 3),
    and with the geometric edge holes, then the IR shadows too, handed to it (APPEARANCE_BASES: the
    term has ``edge`` and ``shadow`` features, which weigh how often the real sensor loses such
    pixels); the variant with the largest IoU on the frames wins. `names` default: every feature,
    ``surface`` only when `p` has a hole map (and the frames their poses). The frames' sizes must be
    the model's native grid (640 x 480 for kinect_v1)."""
    if names is None:
        names = tuple(n for n in HOLE_FEATURES if n != "surface" or p.hole_map is not None)
    real = [(f.depth <= 0) & f.m().covered for f in frames]
    feats = [_frame_features(f, names, p) for f in frames]
    fields = [correlated_normal(f.ref.shape, int(p.hole_cell_px), np.random.default_rng([seed, f.key, 77]))
              for f in frames]
    results = []
    for off in APPEARANCE_BASES:
        base = replace(p, off=tuple(dict.fromkeys(p.off + off)))
        results.append((*_fit_appearance_on(frames, base, seed, names, real, feats, fields), off))
    iou, q, notes, off = max(results, key=lambda r: r[0])
    log(f"fit: appearance holes ({'+'.join(off) + ' off, ' if off else ''}probit on {', '.join(names)}): "
        + ", ".join(f"{x:+.3f}" for x in q.hole_coef) + f"; noise {q.hole_noise:g} (IoU on the fit frames "
        f"{iou:.3f}; with the geometric holes as fitted / edges off / edges and shadows off / grazing too: "
        + " / ".join(f"{r[0]:.3f}" for r in results) + ")")
    notes["bases"] = [{"off": list(r[3]), "iou_fit_frames": r[0]} for r in results]
    return q, notes


def _fit_appearance_on(frames, p: KinectV1Params, seed: int, names, real, feats, fields):
    base = with_effects_off(p, "dropout", "appearance")
    cov = [f.m().covered for f in frames]
    geo = [(simulate_mm(f, base, seed) <= 0) & c for f, c in zip(frames, cov)]
    # the probit on the pixels the other mechanisms leave: P(real hole | features)
    free = [c & ~g for c, g in zip(cov, geo)]
    n_free = sum(int(m.sum()) for m in free)
    stride = max(1, n_free // APPEARANCE_PIXELS)
    X = np.concatenate([x[:, m].T[::stride] for x, m in zip(feats, free)])
    y = np.concatenate([r[m][::stride] for r, m in zip(real, free)])
    coef = fit_probit(X, y)
    eta0 = [hole_index(x, tuple(coef)) for x in feats]
    n_cov = max(1, sum(int(c.sum()) for c in cov))
    target = sum(int(r.sum()) for r in real) / n_cov

    def masks(noise: float, shift: float) -> list[np.ndarray]:
        return [g | ((e + np.float32(shift) + np.float32(noise) * fld > 0) & c)
                for g, e, fld, c in zip(geo, eta0, fields, cov)]

    def rate(ms) -> float:
        return sum(int(m.sum()) for m in ms) / n_cov

    def shift_for(noise: float, wanted: float) -> tuple[float, float]:
        lo, hi = -6.0, 6.0  # the intercept's shift where the hole rate passes `wanted` (bisection)
        for _ in range(25):
            mid = 0.5 * (lo + hi)
            if rate(masks(noise, mid)) > wanted:
                hi = mid
            else:
                lo = mid
        return lo, hi  # rate(lo) <= wanted < rate(hi)

    trials = []
    for noise in APPEARANCE_NOISE:
        s0 = 0.5 * sum(shift_for(noise, target))
        s1 = shift_for(noise, target + APPEARANCE_RATE_SLACK)[0] if APPEARANCE_RATE_SLACK > 0 else s0
        for shift in np.unique(np.linspace(s0, s1, APPEARANCE_SHIFTS)):
            ms = masks(noise, float(shift))
            trials.append((float(np.nanmean([_iou(m, r) for m, r in zip(ms, real)])), noise, float(shift), rate(ms)))
    iou, noise, shift, got = max(trials, key=lambda t: t[0])
    fitted = coef.copy()
    fitted[0] += shift
    q = replace(p, hole_features=tuple(names), hole_coef=tuple(round(float(x), 4) for x in fitted),
                hole_noise=float(noise))
    return iou, q, {"features": list(names), "hole_coef": list(q.hole_coef), "hole_noise": float(noise),
                    "probit_coef": [float(x) for x in coef], "trials": [list(t) for t in trials],
                    "pixels": int(y.size), "iou_fit_frames": iou, "hole_rate_fit_frames": got,
                    "real_hole_rate_fit_frames": target}


def profile_params(p: KinectV1Params) -> dict:
    """The fitted fields of `p` as JSON-ready values (what a sensor profile stores)."""
    out = {}
    for k in FITTED:
        v = getattr(p, k)
        out[k] = list(v) if isinstance(v, tuple) else v
    return out
