"""How faithful is a render to a recording? `simloc compare --data REAL --render DIR [--out REPORT]`.

Every frame of RENDER (usually a digital twin drawn at a recording's poses with the ideal sensor:
`simloc render --scene TWIN.ply --trajectory REAL/seq-02 --sensor ideal`) is matched to the frame of
REAL with the same pose (nearest camera centre, accepted within `pose_tol_m` and `pose_tol_deg`), and
the two are compared:

- coverage: share of REAL's valid depth pixels where the render has a surface;
- depth error |real - render| (metres) on those covered pixels: median, 90th percentile, share
  within 5 cm (REAL's depth.png, the sensor's, or with reference "ideal" its depth.ideal.png;
  the render's depth.ideal.png when it has one);
- holes: REAL's invalid depth on pixels where the render has a surface (the sensor's holes), and
  the render's pixels without surface (for a twin: where the recording never looked);
- colour PSNR (dB) over the pixels where the render's colour shows a surface (pyrender's background
  is exactly black, so a pixel that is (0, 0, 0) in every channel counts as not covered).

Both images of a pair must have the same size; the rigs (camera.json, or the 7-Scenes rig where a
folder has none) are reported, since colour only lines up when the render used the recording's rig.
Summary statistics pool the pixels of all frames (coverage and PSNR: median over frames).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from simloc.errors import ParameterError, SimlocError
from simloc.format import (
    CameraRig,
    FrameRef,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    list_sequence_frames,
    read_color,
    read_depth_png,
    read_pose,
    read_rig,
    sequence_dir_name,
    sequence_numbers,
)
from simloc.format.lock import acquire
from simloc.format.progress import progress as show_progress

WITHIN = 0.05  # metres: the "within 5 cm" share
REPORT_FILES = ("compare.json", "compare.csv", "compare.md", "compare.png")
REFERENCES = ("depth", "ideal")


@dataclass
class CompareConfig:
    data: str  # the recording (7-Scenes layout)
    render: str  # a render at (some of) its poses
    out: str | None = None  # report folder (default RENDER/compare)
    pose_tol_m: float = 0.005
    pose_tol_deg: float = 0.5
    reference: str = "depth"  # REAL's depth.png, or "ideal": its depth.ideal.png (a synthetic recording)
    figure: bool = True
    progress: bool = True


def _frames(root: Path) -> list[FrameRef]:
    refs = []
    for seq in sequence_numbers(root):
        refs += list_sequence_frames(root / sequence_dir_name(seq), seq)
    if not refs:
        raise SimlocError(f"{root}: no frames (expected seq-XX folders of the 7-Scenes layout)")
    return refs


def _orthonormal(R: np.ndarray) -> np.ndarray:
    """The nearest rotations to (N, 3, 3) matrices (recorded 7-Scenes rotations are orthonormal only to
    about 3e-4, enough to read as 1.5 degrees from themselves)."""
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def match_frames(T_render: np.ndarray, T_real: np.ndarray, tol_m: float, tol_deg: float) -> np.ndarray:
    """For each render pose (N, 4, 4), the index of the real pose (M, 4, 4) with the nearest camera
    centre when it lies within tol_m and its rotation within tol_deg; -1 otherwise."""
    tree = cKDTree(T_real[:, :3, 3])
    d, j = tree.query(T_render[:, :3, 3])
    R_rel = np.einsum("nji,njk->nik", _orthonormal(T_render[:, :3, :3]), _orthonormal(T_real[j, :3, :3]))
    cos = np.clip((np.trace(R_rel, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    ok = (d <= tol_m) & (np.degrees(np.arccos(cos)) <= tol_deg)
    return np.where(ok, j, -1)


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """PSNR (dB, peak 255) of two HxWx3 uint8 images over mask (H, W); nan when the mask is empty."""
    if not mask.any():
        return float("nan")
    mse = float(np.mean((a[mask].astype(np.float64) - b[mask].astype(np.float64)) ** 2))
    return 10 * np.log10(255.0**2 / mse) if mse > 0 else float("inf")


def compare_frame(real_depth: np.ndarray, render_depth: np.ndarray, real_rgb: np.ndarray,
                  render_rgb: np.ndarray) -> tuple[dict, np.ndarray]:
    """Statistics of one pair (depths (H, W) float32 metres, 0 = invalid; colours HxWx3 uint8).
    Returns (row, absolute depth errors on covered pixels)."""
    valid, surface = real_depth > 0, render_depth > 0
    cov = valid & surface
    err = np.abs(real_depth[cov] - render_depth[cov]).astype(np.float64)
    colour_mask = np.any(render_rgb > 0, axis=2)
    row = {
        "coverage": float(cov.sum() / max(valid.sum(), 1)),
        "depth_error_median_m": float(np.median(err)) if len(err) else float("nan"),
        "depth_error_p90_m": float(np.percentile(err, 90)) if len(err) else float("nan"),
        "within_5cm": float(np.mean(err < WITHIN)) if len(err) else float("nan"),
        "real_holes": float(np.mean(~valid[surface])) if surface.any() else float("nan"),
        "render_holes": float(np.mean(~surface)),
        "colour_psnr_db": psnr(real_rgb, render_rgb, colour_mask),
        "colour_coverage": float(colour_mask.mean()),
    }
    return row, err


def _rig_summary(rig: CameraRig) -> dict:
    return {"registered": rig.registered, "depth_f": [rig.depth.fx, rig.depth.fy],
            "colour_f": [rig.color.fx, rig.color.fy], "size": [rig.width, rig.height]}


def _reference_path(ref: FrameRef, reference: str) -> Path:
    if reference == "ideal":
        p = ref.stem.with_name(ref.stem.name + ".depth.ideal.png")
        if not p.is_file():
            raise SimlocError(f"--reference ideal: {p} not found (only simloc renders have depth.ideal.png)")
        return p
    return ref.depth_path


def check_config(cfg: CompareConfig) -> tuple[Path, Path, Path]:
    data, render = Path(cfg.data), Path(cfg.render)
    for flag, p in (("--data", data), ("--render", render)):
        if not p.is_dir():
            raise SimlocError(f"{flag} {p}: dataset folder not found")
    for flag, v in (("--pose-tol-m", cfg.pose_tol_m), ("--pose-tol-deg", cfg.pose_tol_deg)):
        if not (np.isfinite(v) and v >= 0):
            raise ParameterError(f"{flag} {v}: expected a non-negative number")
    if cfg.reference not in REFERENCES:
        raise ParameterError(f"--reference {cfg.reference!r}: expected one of {', '.join(REFERENCES)}")
    out = Path(cfg.out) if cfg.out else render / "compare"
    if out.exists() and not out.is_dir():
        raise SimlocError(f"--out {out}: exists and is not a folder")
    return data, render, out


def compare(cfg: CompareConfig) -> dict:
    """Compare RENDER with REAL frame by frame; writes the report into cfg.out and returns its summary."""
    data, render, out = check_config(cfg)
    rig_real, rig_render = read_rig(data), read_rig(render)
    if (rig_real.width, rig_real.height) != (rig_render.width, rig_render.height):
        raise SimlocError(f"--render {render}: frames are {rig_render.width}x{rig_render.height} but --data {data} "
                          f"has {rig_real.width}x{rig_real.height}; render at the recording's size")
    real_refs, render_refs = _frames(data), _frames(render)
    T_real = np.stack([read_pose(r.pose_path) for r in real_refs])
    T_render = np.stack([read_pose(r.pose_path) for r in render_refs])
    match = match_frames(T_render, T_real, cfg.pose_tol_m, cfg.pose_tol_deg)
    if not (match >= 0).any():
        raise SimlocError(f"--render {render}: none of its {len(render_refs)} poses matches a pose of --data {data} "
                          f"within {cfg.pose_tol_m} m and {cfg.pose_tol_deg} deg (render it with "
                          f"--trajectory {data}/seq-XX)")
    rows, errs = [], []
    pairs = [(r, real_refs[j]) for r, j in zip(render_refs, match) if j >= 0]
    for r, q in show_progress(pairs, unit="frame", desc=f"compare {render.name}", disable=not cfg.progress):
        ideal = r.stem.with_name(r.stem.name + ".depth.ideal.png")
        d_render = read_depth_png(ideal if ideal.is_file() else r.depth_path, rig_render.depth_scale)
        d_real = read_depth_png(_reference_path(q, cfg.reference), rig_real.depth_scale)
        c_real, c_render = read_color(q.color_path), read_color(r.color_path)
        for what, a, b in (("depth", d_real, d_render), ("colour", c_real, c_render)):
            if a.shape[:2] != b.shape[:2]:
                raise SimlocError(f"{r.stem}: {what} image is {b.shape[1]}x{b.shape[0]} but {q.stem}'s is "
                                  f"{a.shape[1]}x{a.shape[0]}")
        row, err = compare_frame(d_real, d_render, c_real, c_render)
        rows.append({"render_frame": r.name, "real_frame": q.name, **row})
        errs.append(err)
    summary = summarise(rows, np.concatenate(errs))
    summary.update({"data": str(data.resolve()), "render": str(render.resolve()),
                    "frames_in_render": len(render_refs), "frames_unmatched": int((match < 0).sum()),
                    "reference": cfg.reference, "pose_tol_m": cfg.pose_tol_m, "pose_tol_deg": cfg.pose_tol_deg,
                    "rig_real": _rig_summary(rig_real), "rig_render": _rig_summary(rig_render),
                    "same_rig": bool(np.allclose(rig_real.color.matrix(), rig_render.color.matrix())
                                     and rig_real.registered == rig_render.registered)})
    with acquire(out, "simloc compare"):  # created and locked only once there is a report to write
        write_report(out, summary, rows, pairs if cfg.figure else None, rig_real, rig_render, cfg.reference)
    summary["out"] = str(out)
    return summary


def summarise(rows: list[dict], err: np.ndarray) -> dict:
    def med(key):
        v = np.array([r[key] for r in rows], float)
        v = v[~np.isnan(v)]
        return float(np.median(v)) if len(v) else None

    return {
        "frames": len(rows),
        "coverage_median": med("coverage"),
        "coverage_mean": float(np.mean([r["coverage"] for r in rows])),
        "depth_error_median_m": float(np.median(err)) if len(err) else None,
        "depth_error_p90_m": float(np.percentile(err, 90)) if len(err) else None,
        "within_5cm": float(np.mean(err < WITHIN)) if len(err) else None,
        "real_holes_median": med("real_holes"),
        "render_holes_median": med("render_holes"),
        "colour_psnr_db_median": med("colour_psnr_db"),
    }


SUMMARY_ROWS = (
    ("frames compared", "frames", "{:d}"),
    ("coverage (median over frames)", "coverage_median", "{:.1%}"),
    ("depth error, median", "depth_error_median_m", "mm"),
    ("depth error, 90 %", "depth_error_p90_m", "mm"),
    ("depth within 5 cm", "within_5cm", "{:.1%}"),
    ("recording's holes on the render's surface (median)", "real_holes_median", "{:.1%}"),
    ("render's pixels without surface (median)", "render_holes_median", "{:.1%}"),
    ("colour PSNR over covered pixels (median)", "colour_psnr_db_median", "{:.1f} dB"),
)


def _fmt(v, f: str) -> str:
    if v is None:
        return "-"
    return f"{1000 * v:.1f} mm" if f == "mm" else f.format(v)


def summary_markdown(summary: dict) -> str:
    lines = [f"Compared {summary['render']} with {summary['data']} ({summary['frames']} frames matched by pose, "
             f"{summary['frames_unmatched']} unmatched).", "", "| measure | value |", "|---|---|"]
    lines += [f"| {name} | {_fmt(summary[key], f)} |" for name, key, f in SUMMARY_ROWS]
    if not summary["same_rig"]:
        lines += ["", f"The rigs differ (recording: {summary['rig_real']}, render: {summary['rig_render']}): "
                      f"colour does not line up; render in the recording's rig (--rig source)."]
    return "\n".join(lines) + "\n"


def write_report(out: Path, summary: dict, rows: list[dict], pairs, rig_real, rig_render, reference: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "compare.json", {"summary": summary, "frames": rows})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "compare.csv", buf.getvalue())
    atomic_write_text(out / "compare.md", summary_markdown(summary))
    if pairs:
        atomic_write_bytes(out / "compare.png", figure_png(rows, pairs, rig_real, rig_render, reference))


def figure_png(rows: list[dict], pairs, rig_real: CameraRig, rig_render: CameraRig, reference: str) -> bytes:
    """The frame of median coverage (colours, depths, residual) and the per-frame curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cov = np.array([r["coverage"] for r in rows])
    k = int(np.argsort(cov)[len(cov) // 2])
    r, q = pairs[k]
    ideal = r.stem.with_name(r.stem.name + ".depth.ideal.png")
    d_render = read_depth_png(ideal if ideal.is_file() else r.depth_path, rig_render.depth_scale)
    d_real = read_depth_png(_reference_path(q, reference), rig_real.depth_scale)
    vmax = float(np.percentile(d_real[d_real > 0], 99)) if (d_real > 0).any() else 4.0
    fig, ax = plt.subplots(3, 3, figsize=(13, 11))
    ax[0, 0].imshow(read_color(q.color_path))
    ax[0, 0].set_title(f"recording {q.name}: colour")
    ax[0, 1].imshow(read_color(r.color_path))
    ax[0, 1].set_title("render at the same pose: colour")
    for a_, d, t in ((ax[1, 0], d_real, "recording: depth (m), black = hole"),
                     (ax[1, 1], d_render, "render: depth (m), black = no surface")):
        im = a_.imshow(np.where(d > 0, d, np.nan), cmap="viridis", vmin=0, vmax=vmax)
        a_.set_facecolor("black")
        a_.set_title(t)
        fig.colorbar(im, ax=a_, fraction=0.035)
    res = np.where((d_real > 0) & (d_render > 0), d_real - d_render, np.nan) * 1000
    im = ax[1, 2].imshow(res, cmap="RdBu_r", vmin=-50, vmax=50)
    ax[1, 2].set_facecolor("0.6")
    ax[1, 2].set_title("recording - render (mm), grey = not covered")
    fig.colorbar(im, ax=ax[1, 2], fraction=0.035)
    diff = np.abs(read_color(q.color_path).astype(int) - read_color(r.color_path).astype(int)).mean(2)
    im = ax[0, 2].imshow(diff, cmap="magma", vmin=0, vmax=80)
    ax[0, 2].set_title("|colour difference| (mean of RGB)")
    fig.colorbar(im, ax=ax[0, 2], fraction=0.035)
    for a_ in ax[:2].ravel():
        a_.set_xticks([])
        a_.set_yticks([])
    x = np.arange(len(rows))
    curves = (("coverage", 100, "coverage (%)"), ("depth_error_median_m", 1000, "median |depth error| (mm)"),
              ("colour_psnr_db", 1, "colour PSNR (dB)"))
    for a_, (key, scale, label) in zip(ax[2], curves):
        a_.plot(x, [rw[key] * scale for rw in rows], ".", ms=3)
        a_.set_xlabel("compared frame (render order)")
        a_.set_ylabel(label)
        a_.grid(alpha=0.3)
    fig.suptitle(f"{len(rows)} frames matched by pose; shown: the frame of median coverage ({cov[k]:.0%})")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return buf.getvalue()
