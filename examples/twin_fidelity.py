"""How faithful is a digital twin? Render it at the poses of held-out frames and compare.

    python examples/twin_fidelity.py --real data/room --twin twins/room.ply --out docs/twins [--every 10]

For every `--every`-th frame of the test split of --real, the twin (`simloc reconstruct` output) is
drawn at the frame's pose with the ideal sensor (`simloc render --scene TWIN --trajectory ...`),
and compared with the held-out frame: coverage (share of the frame's valid depth pixels where the
twin has a surface), median absolute depth error (metres) and share within 5 cm on covered pixels
(against depth.ideal.png when the dataset has it, else depth.png), and colour PSNR (dB) on covered
pixels. Writes OUT/fidelity.json, OUT/fidelity.csv and OUT/twin_vs_real.png (a test frame beside
the twin's render at the same pose, colour and depth).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from simloc.format import (  # noqa: E402
    frame_stem,
    list_sequence_frames,
    read_color,
    read_depth_png,
    read_rig,
    sequence_dir_name,
    split_sequences,
)


def render_twin_at(twin: Path, poses: list[Path], out: Path, width: int, height: int) -> Path:
    """The twin drawn at the given pose files (ideal sensor); returns its seq-01 folder."""
    traj = out.parent / (out.name + "-poses")
    traj.mkdir(parents=True, exist_ok=True)
    for k, p in enumerate(poses):
        shutil.copyfile(p, traj / f"{frame_stem(k)}.pose.txt")
    subprocess.run([sys.executable, "-m", "simloc", "render", "--scene", str(twin), "--trajectory", str(traj),
                    "--sensor", "ideal", "--width", str(width), "--height", str(height), "--out", str(out),
                    "--force", "--no-progress"], check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    return out / "seq-01"


def compare(real_stem: Path, twin_stem: Path) -> dict:
    ideal = real_stem.with_name(real_stem.name + ".depth.ideal.png")
    ref = read_depth_png(ideal if ideal.is_file() else real_stem.with_name(real_stem.name + ".depth.png"))
    d = read_depth_png(twin_stem.with_name(twin_stem.name + ".depth.ideal.png"))
    valid = ref > 0
    cov = valid & (d > 0)
    err = np.abs(d[cov] - ref[cov])
    a = read_color(real_stem.with_name(real_stem.name + ".color.png")).astype(np.float64)
    b = read_color(twin_stem.with_name(twin_stem.name + ".color.png")).astype(np.float64)
    mse = float(np.mean((a[cov] - b[cov]) ** 2)) if cov.any() else float("nan")
    return {"coverage": float(cov.sum() / max(valid.sum(), 1)), "errors": err,
            "psnr": 10 * np.log10(255.0**2 / mse) if mse > 0 else float("inf")}


def figure(real_stem: Path, twin_stem: Path, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ideal = real_stem.with_name(real_stem.name + ".depth.ideal.png")
    real_d = read_depth_png(ideal if ideal.is_file() else real_stem.with_name(real_stem.name + ".depth.png"))
    twin_d = read_depth_png(twin_stem.with_name(twin_stem.name + ".depth.ideal.png"))
    vmax = float(np.percentile(real_d[real_d > 0], 99)) if (real_d > 0).any() else 4.0
    fig, ax = plt.subplots(2, 2, figsize=(10, 7.6))
    ax[0, 0].imshow(read_color(real_stem.with_name(real_stem.name + ".color.png")))
    ax[0, 0].set_title("held-out test frame: colour")
    ax[0, 1].imshow(read_color(twin_stem.with_name(twin_stem.name + ".color.png")))
    ax[0, 1].set_title("twin at the same pose: colour")
    panels = ((ax[1, 0], real_d, "test frame: depth (m)"), (ax[1, 1], twin_d, "twin: depth (m), black = unobserved"))
    for a_, d, t in panels:
        im = a_.imshow(np.where(d > 0, d, np.nan), cmap="viridis", vmin=0, vmax=vmax)
        a_.set_facecolor("black")
        a_.set_title(t)
        fig.colorbar(im, ax=a_, fraction=0.035)
    for a_ in ax.ravel():
        a_.set_xticks([])
        a_.set_yticks([])
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--real", required=True, help="dataset whose training split the twin was fused from")
    ap.add_argument("--twin", required=True, help="TWIN.ply")
    ap.add_argument("--out", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--every", type=int, default=10)
    a = ap.parse_args()
    real, out = Path(a.real), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rig = read_rig(real)
    rows, errs, best = [], [], None
    with tempfile.TemporaryDirectory() as tmp:
        for seq in split_sequences(real, a.split):
            refs = list_sequence_frames(real / sequence_dir_name(seq), seq)[:: a.every]
            twin_seq = render_twin_at(Path(a.twin), [r.pose_path for r in refs], Path(tmp) / f"seq{seq}",
                                      rig.width, rig.height)
            for k, r in enumerate(refs):
                c = compare(r.stem, twin_seq / frame_stem(k))
                errs.append(c.pop("errors"))
                rows.append({"frame": r.name, **c})
                if best is None or abs(c["coverage"] - 0.9) < abs(best[0] - 0.9):
                    best = (c["coverage"], r.stem, twin_seq / frame_stem(k), r.name)
        e = np.concatenate(errs) if errs else np.zeros(0)
        cov = np.array([r["coverage"] for r in rows])
        psnr = np.array([r["psnr"] for r in rows if np.isfinite(r["psnr"])])
        summary = {
            "real": str(real.resolve()), "twin": str(Path(a.twin).resolve()), "split": a.split, "every": a.every,
            "frames": len(rows),
            "median_abs_depth_error_m": float(np.median(e)) if len(e) else None,
            "within_5cm": float(np.mean(e < 0.05)) if len(e) else None,
            "mean_abs_depth_error_m": float(np.mean(e)) if len(e) else None,
            "p90_abs_depth_error_m": float(np.percentile(e, 90)) if len(e) else None,
            "coverage_median": float(np.median(cov)), "coverage_mean": float(np.mean(cov)),
            "frames_with_coverage_over_0.5": float(np.mean(cov > 0.5)),
            "psnr_db_median": float(np.median(psnr)) if len(psnr) else None,
        }
        (out / "fidelity.json").write_text(json.dumps({"summary": summary, "frames": rows}, indent=1) + "\n")
        keys = [k for k in summary if k not in ("real", "twin", "split")]
        (out / "fidelity.csv").write_text(",".join(keys) + "\n" + ",".join(str(summary[k]) for k in keys) + "\n")
        if best is not None:
            figure(best[1], best[2], out / "twin_vs_real.png", f"{best[3]} (coverage {best[0]:.0%})")
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
