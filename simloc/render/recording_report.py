"""The table and figure of `simloc calibrate --recording`: the real sensor, the default kinect_v1
model and the calibrated one on held-out frames, side by side (simloc.render.recording_calibration)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simloc.sensors.fit import Frame, simulate_mm
from simloc.sensors.kinect_v1 import KinectV1Params
from simloc.sensors.residual import ANGLE_BINS, DEPTH_BINS, LUMA_BINS, VARIOGRAM_LAGS, residual

NAMES = (("real", "real"), ("default", "default model"), ("calibrated", "calibrated model"))


def _f(x, nd: int = 1, pct: bool = False) -> str:
    if x is None or not np.isfinite(x):
        return "-"
    return f"{100 * x:.{nd}f}" if pct else f"{x:.{nd}f}"


def table_markdown(rep: dict) -> str:
    """Markdown: spread and bias per depth bin, holes by cause, spatial structure, quantisation,
    IoU, the goals, and the synthetic control."""
    r, d, c = rep["real"], rep["default"], rep["calibrated"]
    src = rep.get("source", {})
    L = [f"Held-out frames: {src.get('eval_frames', '?')} (fit on {src.get('fit_frames', '?')}), "
         f"split {src.get('split', '?')}, every {src.get('every', '?')}-th frame; residual = depth - twin's ideal "
         f"depth at the same pose; sd = IQR / 1.349.", "",
         "| depth (m) | real bias (mm) | real sd (mm) | default sd (mm) | default / real | calibrated sd (mm) "
         "| calibrated / real | calibrated bias (mm) |", "|---|---|---|---|---|---|---|---|"]
    for i, (lo, hi) in enumerate(DEPTH_BINS):
        ratio_d = d["sd_mm"][i] / r["sd_mm"][i] if r["sd_mm"][i] else np.nan
        ratio_c = c["sd_mm"][i] / r["sd_mm"][i] if r["sd_mm"][i] else np.nan
        L.append(f"| {lo:g}-{hi:g} | {_f(r['bias_mm'][i])} | {_f(r['sd_mm'][i])} | {_f(d['sd_mm'][i])} | "
                 f"{_f(ratio_d, 2)} | {_f(c['sd_mm'][i])} | {_f(ratio_c, 2)} | {_f(c['bias_mm'][i])} |")
    added = rep.get("control", {}).get("added_sd_mm_angle")
    L += ["", "Spread by incidence angle (all pixels of the depth bins above; the synthetic control's column: what "
              "the twin of the model's own renders adds in quadrature, with exact poses):", "",
          "| incidence (deg) | real sd (mm) | default sd (mm) | calibrated sd (mm) | calibrated / real "
          "| added by the pipeline (mm) |", "|---|---|---|---|---|---|"]
    for i, (lo, hi) in enumerate(ANGLE_BINS):
        ratio_c = c["sd_mm_angle"][i] / r["sd_mm_angle"][i] if r["sd_mm_angle"][i] else np.nan
        L.append(f"| {lo}-{hi} | {_f(r['sd_mm_angle'][i])} | {_f(d['sd_mm_angle'][i])} | {_f(c['sd_mm_angle'][i])} "
                 f"| {_f(ratio_c, 2)} | {_f(added[i]) if added else '-'} |")
    L += ["", "| holes (% of covered pixels) | real | default | calibrated |", "|---|---|---|---|"]
    rows = [("all", "hole_rate", None)]
    rows += [(f"depth {lo:g}-{hi:g} m", "hole_rate_depth", i) for i, (lo, hi) in enumerate(DEPTH_BINS)]
    rows += [(f"incidence {lo}-{hi} deg", "hole_rate_angle", i) for i, (lo, hi) in enumerate(ANGLE_BINS)]
    if "hole_rate_luma" in r and np.isfinite(r["hole_rate_luma"]).any():
        rows += [(f"twin colour luma {lo:g}-{hi:g}", "hole_rate_luma", i) for i, (lo, hi) in enumerate(LUMA_BINS)]
    rows += [("within 3 px of a depth edge", "hole_rate_edge", None), ("away from edges", "hole_rate_off_edge", None),
             ("IR-shadow side (left of a foreground edge)", "hole_rate_shadow", None),
             ("lit side (right of a foreground edge)", "hole_rate_lit", None)]
    for label, key, i in rows:
        vals = [s[key] if i is None else s[key][i] for s in (r, d, c)]
        L.append(f"| {label} | " + " | ".join(_f(v, 1, pct=True) for v in vals) + " |")
    L += ["", "| | real | default | calibrated |", "|---|---|---|---|"]
    L.append("| hole-mask IoU with the real holes | - | " + f"{_f(d['hole_iou'], 3)} | {_f(c['hole_iou'], 3)} |")
    L.append("| hole-mask IoU with another draw of itself (real: with the next frame, 1/30 s later) | "
             + f"{_f(r.get('hole_iou_next_frame'), 3)} | "
             + f"{_f(d['hole_iou_model_vs_model'], 3)} | {_f(c['hole_iou_model_vs_model'], 3)} |")
    for key, label, scale in (("nugget_sd", "short-range sd (inverse depth, 1e-3/m)", 1e3),
                              ("sill_sd", "correlated sd (inverse depth, 1e-3/m)", 1e3),
                              ("length_px", "correlation length (px)", 1.0)):
        L.append(f"| {label} | " + " | ".join(_f(s["variogram_fit"][key] * scale, 2) for s in (r, d, c)) + " |")
    for z in r["quantisation_step_mm"]:
        L.append(f"| quantisation step at {z} m (mm) | "
                 + " | ".join(_f(s["quantisation_step_mm"][z], 1) for s in (r, d, c)) + " |")
    app = rep.get("fit", {}).get("appearance", {})
    if "hole_coef" in app:
        L += ["", f"Appearance hole term (fitted; hole where eta + {app['hole_noise']:g} g > 0, g a blob field): "
                  "eta = " + f"{app['hole_coef'][0]:+.3f} "
                  + " ".join(f"{c:+.3f} {n}" for n, c in zip(app["features"], app["hole_coef"][1:]))
                  + f"; IoU on the fit frames {_f(app['iou_fit_frames'], 3)}."]
    g = rep["goals"]
    L += ["", "| goal on held-out frames | default | calibrated |", "|---|---|---|"]
    L.append("| sd within 15 % of real in every bin 0.5-3.5 m | "
             + " | ".join(("yes" if g[n]["sd_within_15pc"] else "no") + " (ratios "
                          + ", ".join(_f(x, 2) for x in g[n]["sd_ratio"]) + ")" for n in ("default", "calibrated"))
             + " |")
    L.append("| hole rate within 1.5 points | "
             + " | ".join(("yes" if g[n]["hole_rate_ok"] else "no") + f" ({g[n]['hole_rate_diff_points']:+.1f})"
                          for n in ("default", "calibrated")) + " |")
    L.append("| hole-mask IoU >= 0.45 | "
             + " | ".join(("yes" if g[n]["hole_iou_ok"] else "no") + f" ({_f(g[n]['hole_iou'], 3)})"
                          for n in ("default", "calibrated")) + " |")
    iv = {n: g[n].get("intervals") for n in ("default", "calibrated")}
    if all(iv.values()):
        L += ["", f"Each goal's measure with its 95 % interval [low, high] over the {iv['calibrated']['frames']} "
                  f"held-out frames, resampled with replacement ({iv['calibrated']['resamples']} resamples):", "",
              "| measure | frames with pixels there | default | calibrated |", "|---|---|---|---|"]

        def cell(name, key, i=None, nd=2):
            v = g[name][key] if i is None else g[name][key][i]
            lo, hi = iv[name][key] if i is None else iv[name][key][i]
            return f"{_f(v, nd)} [{_f(lo, nd)}, {_f(hi, nd)}]"

        for i, (lo, hi) in enumerate(DEPTH_BINS):
            L.append(f"| sd ratio {lo:g}-{hi:g} m | {iv['calibrated']['frames_in_bin'][i]} | "
                     + " | ".join(cell(n, "sd_ratio", i) for n in ("default", "calibrated")) + " |")
        L.append(f"| hole rate difference (points) | {iv['calibrated']['frames']} | "
                 + " | ".join(cell(n, "hole_rate_diff_points", nd=1) for n in ("default", "calibrated")) + " |")
        L.append(f"| hole-mask IoU | {iv['calibrated']['frames']} | "
                 + " | ".join(cell(n, "hole_iou", nd=3) for n in ("default", "calibrated")) + " |")
    if "control" in rep:
        ct = rep["control"]
        L += ["", f"Synthetic control ({ct['frames']} frames: the default model rendered from the twin, a second "
                  f"twin fused from {ct['twin_fused_frames']} such frames; model-vs-model hole IoU through the "
                  f"pipeline {_f(ct['hole_iou_model_vs_model'], 3)}):", "",
              "| depth (m) | model vs its true ideal depth: sd (mm) | model vs the twin of its renders: sd (mm) "
              "| added by the pipeline (mm) |", "|---|---|---|---|"]
        for i, (lo, hi) in enumerate(DEPTH_BINS):
            L.append(f"| {lo:g}-{hi:g} | {_f(ct['truth']['sd_mm'][i])} | {_f(ct['through_twin']['sd_mm'][i])} | "
                     f"{_f(ct['added_sd_mm'][i])} |")
    return "\n".join(L) + "\n"


def _pick_frame(frames: list[Frame]) -> Frame:
    """The held-out frame with the most covered pixels in 1-3 m (a representative view)."""
    score = [np.mean((f.ref > 1.0) & (f.ref < 3.0)) for f in frames]
    return frames[int(np.argmax(score))]


def figure(rep: dict, frames: list[Frame], params: KinectV1Params, seed: int, path: str | Path) -> None:
    """Row 1: a held-out real frame, the default and the calibrated model at its pose (holes white);
    row 2: their residuals; row 3: sd and hole rate per depth bin, holes per incidence angle and the
    residual's variogram (real, default, calibrated)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = _pick_frame(frames)
    sims = {"default": simulate_mm(f, KinectV1Params(), seed), "calibrated": simulate_mm(f, params, seed)}
    imgs = {"real": f.depth, **sims}
    fig, ax = plt.subplots(3, 4, figsize=(17, 11))
    cmap = plt.get_cmap("viridis").with_extremes(bad="white")
    vmax = float(np.percentile(f.ref[f.ref > 0], 99)) if (f.ref > 0).any() else 4.0
    ax[0, 0].imshow(np.where(f.ref > 0, f.ref, np.nan), cmap=cmap, vmin=0.5, vmax=vmax)
    ax[0, 0].set_title("twin's ideal depth (white: no surface)")
    cov = f.m().covered
    real_h, cal_h = (f.depth <= 0) & cov, (sims["calibrated"] <= 0) & cov
    over = np.full(f.ref.shape + (3,), 0.15, np.float32)  # no surface (or the dead band): dark
    over[cov] = 0.85
    over[real_h & cal_h] = (0.1, 0.7, 0.1)
    over[real_h & ~cal_h] = (0.85, 0.1, 0.1)
    over[~real_h & cal_h] = (0.1, 0.3, 0.9)
    union = int((real_h | cal_h).sum())
    ax[1, 0].imshow(over)
    ax[1, 0].set_title(f"holes: green both, red real only, blue calibrated only\n(IoU "
                       f"{(real_h & cal_h).sum() / max(union, 1):.2f} in this frame; residuals: red farther)",
                       fontsize=9)
    for j, (key, label) in enumerate(NAMES, start=1):
        d = imgs[key]
        ax[0, j].imshow(np.where(d > 0, d, np.nan), cmap=cmap, vmin=0.5, vmax=vmax)
        ax[0, j].set_title(f"{label}: depth (white: hole)")
        im = ax[1, j].imshow(residual(d, f.ref) * 1e3, cmap="coolwarm", vmin=-30, vmax=30)
        ax[1, j].set_title(f"{label}: residual (mm)")
    fig.colorbar(im, ax=ax[1, 3], fraction=0.035)
    for a in ax[:2].ravel():
        a.set_xticks([])
        a.set_yticks([])
    centres = [0.5 * (lo + hi) for lo, hi in DEPTH_BINS]
    styles = {"real": ("k", "o-"), "default": ("tab:blue", "s--"), "calibrated": ("tab:red", "^-")}
    for key, label in NAMES:
        s = rep[key]
        col, st = styles[key]
        ax[2, 0].plot(centres, s["sd_mm"], st, color=col, label=label)
        ax[2, 1].plot(centres, 100 * np.asarray(s["hole_rate_depth"]), st, color=col, label=label)
        ax[2, 2].plot([0.5 * (lo + hi) for lo, hi in ANGLE_BINS], 100 * np.asarray(s["hole_rate_angle"]), st,
                      color=col, label=label)
        ax[2, 3].loglog(VARIOGRAM_LAGS, np.sqrt(np.asarray(s["variogram"])) * 1e3, st, color=col, label=label)
    r = np.asarray(rep["real"]["sd_mm"])
    ax[2, 0].fill_between(centres, 0.85 * r, 1.15 * r, color="k", alpha=0.12, label="real +-15 %")
    ax[2, 0].set(xlabel="twin depth (m)", ylabel="residual robust sd (mm)", title="spread per depth bin")
    ax[2, 1].set(xlabel="twin depth (m)", ylabel="holes (% of covered pixels)", title="holes per depth bin")
    ax[2, 2].set(xlabel="incidence angle (deg)", ylabel="holes (% of covered pixels)",
                 title="holes per incidence angle")
    ax[2, 3].set(xlabel="lag (px)", ylabel="sqrt(semivariogram), 1e-3/m",
                 title="spatial structure (inverse depth, plane removed)")
    for a in ax[2]:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    g, src = rep["goals"]["calibrated"], rep.get("source", {})
    fig.suptitle(f"kinect_v1 against the recording, split {src.get('split', '?')}: {src.get('eval_frames', '?')} "
                 f"frames the fit did not see (fit on {src.get('fit_frames', '?')}, seed {src.get('seed', '?')}); "
                 f"calibrated sd within 15 % in every bin: {'yes' if g['sd_within_15pc'] else 'no'}, hole rate "
                 f"{g['hole_rate_diff_points']:+.1f} points, hole IoU {g['hole_iou']:.3f}")
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)
