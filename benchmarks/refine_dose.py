"""Accuracy of the `--refine icp` stage against depth quality and label drift, without a regressor.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/refine_dose.py --data DIR --out OUT \
        [--depth ideal,kinect_v1@0,0.5,1,2,4,8,stereo] [--labels exact,drift:5cm,2deg] [--frames 60] [--seeds 3]

The study's datasets are made from DIR (a simloc dataset with ideal depth) exactly as `fusionloc
study` makes them (`simloc degrade`, or a stereo render; labels drifted by
fusionloc.experiments.labels), into OUT/datasets. For every (condition, labels): a map built from
the training frames (their sensor depth and their, possibly drifted, poses), then --frames evenly
spaced test frames refined from the exact pose moved by --offset metres and 3 degrees in a random
direction (the error of the regressors here), one draw of directions per --seeds; errors against
the exact test poses. Prints a Markdown table: mean ± 95 % CI over the draws, and the difference
to ideal paired by draw. This isolates the refinement stage: a regressor's own errors are not in it.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.refine import perturb  # noqa: E402
from fusionloc.data.reader import SevenScenesReader  # noqa: E402
from fusionloc.evaluation.refine import IcpConfig, PointMap, refine_pose  # noqa: E402
from fusionloc.experiments.labels import make_label_dataset, parse_labels  # noqa: E402
from fusionloc.experiments.study import make_condition_dataset, parse_condition, split_conditions  # noqa: E402
from fusionloc.experiments.study_results import mean_ci  # noqa: E402


def refine_cell(ds: Path, frames: int, offset: float, seeds: int) -> list[dict]:
    cfg = IcpConfig()
    pmap = PointMap.from_frames(SevenScenesReader(ds, "train", load_color=False), cfg)
    test = SevenScenesReader(ds, "test", load_color=False, max_frames=frames)
    exact = SevenScenesReader(ds, "test", load_color=False, max_frames=frames).poses  # test poses are exact
    out = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        t_err, r_err, conv = [], [], []
        for i in range(len(test)):
            fr = test.read(i)
            T = exact[i]
            r = refine_pose(pmap, fr.depth, test.rig.depth, perturb(T, rng, offset, 3.0))
            t_err.append(np.linalg.norm(r.T_world_cam[:3, 3] - T[:3, 3]))
            R = r.T_world_cam[:3, :3].T @ T[:3, :3]
            r_err.append(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
            conv.append(r.converged)
        t_err, r_err, conv = map(np.asarray, (t_err, r_err, conv))
        out.append({"t": float(np.median(t_err)), "r": float(np.median(r_err)), "conv": float(conv.mean()),
                    "w5": float(np.mean((t_err <= 0.05) & (r_err <= 5))),
                    "t_conv": float(np.median(t_err[conv])) if conv.any() else float("nan")})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--depth", default="ideal,kinect_v1@0,0.5,1,2,4,8,stereo")
    ap.add_argument("--labels", default="exact,drift:5cm,2deg")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--offset", type=float, default=0.26)
    a = ap.parse_args()
    src, out = Path(a.data), Path(a.out)
    conds = [parse_condition(c) for c in split_conditions(a.depth)]
    labs = parse_labels(a.labels)
    res = {}
    t0 = time.perf_counter()
    for c in conds:
        ds = make_condition_dataset(src, c, out / "datasets" / c.slug, workers=2)
        for lab in labs:
            dl = make_label_dataset(ds, lab, out / "datasets" / f"{c.slug}__labels_{lab.slug}", 0)
            res[c.label, lab.label] = refine_cell(dl, a.frames, a.offset, a.seeds)
            m = res[c.label, lab.label]
            print(f"{c.label:14s} {lab.label:16s} median {1e3 * np.mean([x['t'] for x in m]):7.1f} mm, "
                  f"converged {np.mean([x['conv'] for x in m]):.0%} ({time.perf_counter() - t0:.0f} s)", flush=True)
    lines = [f"ICP from {a.offset:g} m / 3 deg off, {a.frames} test frames, {a.seeds} draws; mean ± 95 % CI over draws",
             "", "| depth | labels | median translation (mm) | median rotation (deg) | converged | within 5 cm, 5 deg "
             "| median of the converged (mm) | translation minus ideal's (mm, paired) |",
             "|---|---|---|---|---|---|---|---|"]
    for (c, lab), m in res.items():
        def cell(key, scale=1.0, f="{:.1f}", m=m):
            mu, h, n = mean_ci([scale * x[key] for x in m])
            return f"{f.format(mu)} ± {f.format(h)}" if n > 1 else f.format(mu)
        ref = res.get(("ideal", lab))
        diff = "-"
        if ref is not None and c != "ideal":
            mu, h, _ = mean_ci([1e3 * (x["t"] - y["t"]) for x, y in zip(m, ref)])
            diff = f"{mu:+.1f} ± {h:.1f}" + (" *" if abs(mu) > h else "")
        lines.append(f"| {c} | {lab} | {cell('t', 1e3)} | {cell('r', 1.0, '{:.3f}')} | {cell('conv', 1.0, '{:.2f}')} "
                     f"| {cell('w5', 1.0, '{:.2f}')} | {cell('t_conv', 1e3)} | {diff} |")
    text = "\n".join(lines) + "\n"
    print()
    print(text)
    (out / "refine_dose.md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
