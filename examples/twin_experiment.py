"""Does training on real + digital-twin views beat training on real frames alone?

    python examples/twin_experiment.py --out runs/twin-experiment [--seeds 3] [--models ...]

The experiment of the digital-twin docs page (docs/synthetic-then-real.md), end to end on a CPU:

1. A "real" dataset whose training frames are sparse in pose: `room` is planned as four walks of
   the room's tour (`--frames-per-sequence` each); the first three are training walks thinned to
   every `--every`-th pose, the fourth is the test walk with all its poses (with `--test-jitter`,
   each of them moved by a random perturbation in free space, so that the test walk strays from
   the tour further than the training walks do). The thinned poses are
   rendered with the Kinect v1 model (`simloc render --trajectory`). Under `--val-split heldout`
   the third training walk is the validation set, so the networks train on the first two.
2. Its twin from the training split (`simloc reconstruct`), and the twin's fidelity at the
   held-out test poses (`simloc compare`: coverage, depth error, holes, colour PSNR, figure).
3. Twin views around the poses of the two training walks (`simloc render --scene TWIN.ply
   --trajectory ... --jitter ... --copies K`, Kinect v1 model).
4. Each model trained on real only and on real + twin views (`--extra-train`, `--extra-ratio`),
   with the same seeds and the same budget in optimisation steps: real only trains for
   epochs / (1 - extra_ratio) epochs, so both see as many batches. best.pt is selected on the
   held-out training walk, never on the test walk; best.pt and last.pt are both evaluated on
   every test frame.

Writes OUT/results.{json,csv,md} (per model and training set: mean and 95 % interval over the
seeds of the median errors; the relative change of real + twin against real only, paired by
seed, with its interval) and OUT/results.png. Resumable: each step is skipped when its output
is complete, each run continues from its checkpoint.
"""

from __future__ import annotations

import argparse
import csv
import io
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fusionloc.data.dataset import DataConfig  # noqa: E402
from fusionloc.data.pointcloud import SamplingConfig  # noqa: E402
from fusionloc.data.transforms import ImageConfig  # noqa: E402
from fusionloc.evaluation.report import read_metrics  # noqa: E402
from fusionloc.experiments.runs import check_models, train_and_evaluate  # noqa: E402
from fusionloc.experiments.study_results import mean_ci  # noqa: E402
from fusionloc.models import ModelConfig  # noqa: E402
from fusionloc.models.pointnet2 import PointNetConfig  # noqa: E402
from fusionloc.training.train import TrainConfig  # noqa: E402
from simloc.format import (  # noqa: E402
    atomic_write_json,
    atomic_write_text,
    frame_stem,
    pose_indices,
    read_split,
    sequence_dir_name,
)

log = logging.getLogger("twin_experiment")
ARMS = ("real", "real+twin")
KEYS = [("median_translation_m", "median translation (m)", "{:.3f}"),
        ("median_rotation_deg", "median rotation (deg)", "{:.2f}")]


def sh(*cmd: str) -> None:
    """A project command in a child process (simloc's renderer and Open3D stay out of this one)."""
    log.info("$ %s", " ".join(cmd))
    subprocess.run([sys.executable, *cmd], check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})


def complete(folder: Path) -> bool:
    return (folder / "manifest.json").is_file() and (folder / "TestSplit.txt").is_file()


def make_sparse_poses(plan: Path, out: Path, every: int, test_walk: Path | None = None) -> dict:
    """Pose folders for the "real" dataset: training walks 1-3 thinned to every `every`-th pose,
    walk 4 (the test walk, or the sequence folder `test_walk` instead) whole; returns the frame
    counts."""
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    counts = {}
    for seq in (1, 2, 3, 4):
        src = test_walk if (seq == 4 and test_walk is not None) else plan / sequence_dir_name(seq)
        frames = pose_indices(src)
        keep = frames if seq == 4 else frames[::every]
        dst = tmp / sequence_dir_name(seq)
        dst.mkdir(parents=True)
        for k, index in enumerate(keep):
            shutil.copyfile(src / f"{frame_stem(index)}.pose.txt", dst / f"{frame_stem(k)}.pose.txt")
        counts[seq] = len(keep)
    (tmp / "TestSplit.txt").write_text("sequence4\n")
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    return counts


def inner_loop_scene(src: Path, scale: float, out: Path) -> Path:
    """A copy of the room's scene file whose camera tour is the original one scaled by `scale`
    about its centroid (same geometry, so the same world coordinates): a test walk along it looks
    at the same surfaces from positions the training walks do not pass."""
    import re
    import tomllib

    text = src.read_text()
    path = np.asarray(tomllib.loads(text)["camera"]["path"], float)
    c = path.mean(0)
    moved = c + scale * (path - c)
    moved[:, 2] = path[:, 2]  # heights as they were
    block = "path = [" + ", ".join("[" + ", ".join(f"{v:.3f}" for v in p) + "]" for p in moved) + "]\n"
    new, n = re.subn(r"(?ms)^path = \[\[.*?\]\]\n", block, text, count=1)
    if n != 1:
        raise SystemExit(f"{src}: no [camera] path = [[...]] to move")
    out.write_text(new)
    return out


def train_config(args, epochs: int, extra: list[str], seed: int) -> TrainConfig:
    """The demo's CPU recipe (fusionloc demo): ResNet18 at 64 px, 512 points through the small
    PointNet++ with a 512-wide theta, Adam 1e-3, random initialisation."""
    return TrainConfig(
        val_split="heldout", epochs=epochs, batch_size=args.batch_size, lr=1e-3, weight_decay=5e-4,
        val_every=max(1, epochs // 10), device=args.device, workers=0, seed=seed,
        progress=not args.no_progress, extra_train=extra, extra_ratio=args.extra_ratio if extra else None,
        model_config=ModelConfig(backbone="resnet18", pretrained="none", feat_dim=512, fusion_dim=512,
                                 point=PointNetConfig.small(), theta_dim=512),
        data_config=DataConfig(image=ImageConfig.for_size(64), sampling=SamplingConfig(num_points=512),
                               cache=True))


def twin_fidelity(real: Path, twin: Path, out: Path, size: list[str]) -> None:
    """The twin drawn (ideal sensor) at every 10th pose of the test walk, against those frames
    (`simloc compare --reference ideal`: coverage, depth error against the walk's noise-free depth, holes,
    colour PSNR, figure) into OUT/fidelity."""
    poses = out / "fidelity-poses"
    poses.mkdir(parents=True, exist_ok=True)
    test = real / sequence_dir_name(read_split(real / "TestSplit.txt")[0])
    for k, i in enumerate(pose_indices(test)[::10]):
        shutil.copyfile(test / f"{frame_stem(i)}.pose.txt", poses / f"{frame_stem(k)}.pose.txt")
    sh("-m", "simloc", "render", "--scene", str(twin), "--trajectory", str(poses), "--sensor", "ideal", *size,
       "--out", str(out / "fidelity-render"), "--force", "--no-progress")
    sh("-m", "simloc", "compare", "--data", str(real), "--render", str(out / "fidelity-render"), "--out",
       str(out / "fidelity"), "--reference", "ideal", "--no-progress")


def build_data(args, out: Path) -> tuple[Path, Path]:
    """Steps 1-3: the sparse "real" dataset, its twin and fidelity, the twin views."""
    size = ["--width", str(args.width), "--height", str(args.height)]
    plan, poses, real = out / "plan", out / "poses", out / "real"
    twin, views = out / "twin" / "room.ply", out / "views"
    if not complete(real):
        if not complete(plan):
            sh("-m", "simloc", "render", "--scene", "room", "--sensor", "ideal", "--sequences", "4",
               "--test-sequences", "1", "--frames", str(4 * args.frames_per_sequence), *size,
               "--seed", str(args.data_seed), "--out", str(plan), "--force", "--no-progress")
        walk = None
        if args.test_path_scale is not None:  # the test walk follows another loop through the room
            walk = out / "test-walk"
            if not complete(walk):
                scene = inner_loop_scene(ROOT / "scenes" / "room.toml", args.test_path_scale,
                                         out / "room-test-path.toml")
                sh("-m", "simloc", "render", "--scene", str(scene), "--sensor", "ideal", "--sequences", "2",
                   "--test-sequences", "1", "--frames", str(2 * args.frames_per_sequence), *size,
                   "--seed", str(args.data_seed + 3), "--out", str(walk), "--force", "--no-progress")
            walk = walk / "seq-02"
        elif args.test_jitter:  # the test walk strays further from the tour than the training walks
            walk = out / "test-walk"
            if not complete(walk):
                sh("-m", "simloc", "render", "--scene", "room", "--trajectory", str(plan / "seq-04"),
                   "--jitter", args.test_jitter, "--sensor", "ideal", *size, "--seed", str(args.data_seed + 3),
                   "--out", str(walk), "--force", "--no-progress")
            walk = next(walk.glob("seq-*"))
        counts = make_sparse_poses(plan, poses, args.every, walk)
        log.info("sparse poses: %s", counts)
        sh("-m", "simloc", "render", "--scene", "room", "--trajectory", str(poses), "--sensor", "kinect_v1",
           *size, "--seed", str(args.data_seed + 1), "--out", str(real), "--force", "--no-progress")
    if not (twin.is_file() and twin.with_suffix(".json").is_file()):
        twin.parent.mkdir(parents=True, exist_ok=True)
        sh("-m", "simloc", "reconstruct", "--data", str(real), "--out", str(twin), "--no-progress")
    if not (out / "fidelity" / "compare.json").is_file():
        twin_fidelity(real, twin, out, size)
    if not complete(views):
        sh("-m", "simloc", "render", "--scene", str(twin), "--trajectory", str(real / "seq-01"),
           "--trajectory", str(real / "seq-02"), "--jitter", args.jitter, "--copies", str(args.copies),
           "--sensor", "kinect_v1", *size, "--seed", str(args.data_seed + 2), "--out", str(views),
           "--force", "--no-progress")
    return real, views


def run_all(args, out: Path, real: Path, views: Path, models: list[str]) -> list[dict]:
    """Step 4: every (model, training set, seed) run; returns one row per run."""
    rows = []
    real_epochs = int(round(args.epochs / (1.0 - args.extra_ratio)))
    for model in models:
        for arm in ARMS:
            for s in range(args.seeds):
                run = out / "runs" / model / arm / f"seed{s}"
                extra = [str(views)] if arm == "real+twin" else []
                epochs = args.epochs if extra else real_epochs
                t0 = time.time()
                best = train_and_evaluate(real, model, train_config(args, epochs, extra, s), run)
                last = read_metrics(run / "eval_test_last" / "metrics.json")
                rows.append({"model": model, "train": arm, "seed": s, "epochs": epochs,
                             **{f"best_{k}": best[k] for k, _, _ in KEYS},
                             **{f"last_{k}": last[k] for k, _, _ in KEYS},
                             "best_within_25cm_25deg": best.get("within_25cm_25deg"),
                             "mean_position_baseline_m": best.get("baseline_mean_position_median_translation_m"),
                             "frames_test": best.get("frames"), "run": str(run.relative_to(out)),
                             "wall_s": round(time.time() - t0, 1)})
                atomic_write_json(out / "rows.json", rows)
    return rows


def values(rows, model, arm, key) -> dict[int, float]:
    return {r["seed"]: float(r[key]) for r in rows if r["model"] == model and r["train"] == arm}


def summarise(rows: list[dict], models: list[str]) -> list[dict]:
    """Per model and checkpoint: mean ± 95 % CI per arm, and the paired relative change."""
    out = []
    for model in models:
        for ckpt in ("best", "last"):
            rec = {"model": model, "checkpoint": ckpt}
            for key, _, _ in KEYS:
                a, b = values(rows, model, "real", f"{ckpt}_{key}"), values(rows, model, "real+twin", f"{ckpt}_{key}")
                for arm, v in (("real", a), ("real+twin", b)):
                    m, h, n = mean_ci(v.values())
                    rec[f"{arm}_{key}"], rec[f"{arm}_{key}_ci95"], rec["seeds"] = m, h, n
                seeds = sorted(set(a) & set(b))
                m, h, n = mean_ci([(b[s] - a[s]) / a[s] for s in seeds])
                rec[f"change_{key}"], rec[f"change_{key}_ci95"] = m, h
            out.append(rec)
    return out


def _pm(m, h, f):
    return "-" if not np.isfinite(m) else (f.format(m) + ("" if not np.isfinite(h) else f" ± {f.format(h)}"))


def _pct(m, h):
    if not np.isfinite(m):
        return "-"
    text = f"{100 * m:+.0f} %" + ("" if not np.isfinite(h) else f" ± {100 * h:.0f}")
    beyond = np.isfinite(h) and abs(m) > h
    return f"**{text}**" if beyond else text


def results_md(summary: list[dict], args) -> str:
    lines = ["# Real only against real + twin views", "",
             f"Mean ± 95 % interval (Student t) over seeds 0-{args.seeds - 1}; the change is real + twin "
             "against real only, paired by seed (**bold**: the interval excludes 0). best.pt is selected "
             "on the held-out training walk; both checkpoints are evaluated on the test walk.", ""]
    for key, title, f in KEYS:
        lines += [f"## {title}", "", "| model | checkpoint | real only | real + twin | change |",
                  "|---|---|---|---|---|"]
        for r in summary:
            lines.append(f"| {r['model']} | {r['checkpoint']}.pt | {_pm(r[f'real_{key}'], r[f'real_{key}_ci95'], f)} "
                         f"| {_pm(r[f'real+twin_{key}'], r[f'real+twin_{key}_ci95'], f)} "
                         f"| {_pct(r[f'change_{key}'], r[f'change_{key}_ci95'])} |")
        lines.append("")
    return "\n".join(lines)


def plot(rows: list[dict], models: list[str], path: Path) -> None:
    """Median translation error per model: each seed as a dot, mean and 95 % interval as a bar
    with whiskers; categories side by side, nothing joined by lines."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    colours = {"real": "tab:blue", "real+twin": "tab:orange"}
    top = 0.0
    for ax, ckpt in zip(axes, ("best", "last")):
        for i, model in enumerate(models):
            for j, arm in enumerate(ARMS):
                v = values(rows, model, arm, f"{ckpt}_median_translation_m")
                if not v:
                    continue
                m, h, _ = mean_ci(v.values())
                x = i + (j - 0.5) * 0.35
                ax.bar(x, m, width=0.3, color=colours[arm], alpha=0.35,
                       label=("real only" if arm == "real" else "real + twin views") if i == 0 else None)
                if np.isfinite(h):
                    ax.errorbar(x, m, yerr=h, color="k", capsize=4, ls="none")
                ax.plot(np.full(len(v), x), list(v.values()), "o", color=colours[arm], ms=4)
                top = max(top, m + (h if np.isfinite(h) else 0.0), *v.values())
        ax.set_xticks(range(len(models)), models)
        ax.set_title(f"{ckpt}.pt on the test walk")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("median translation error (m)")
    axes[0].set_ylim(0, 1.3 * top)  # headroom: the legend sits above the whiskers
    axes[0].legend(loc="upper left", ncol=2)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


def write_results(out: Path, rows: list[dict], models: list[str], args) -> None:
    summary = summarise(rows, models)
    atomic_write_json(out / "results.json", {"config": vars(args), "rows": rows, "summary": summary})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(summary[0]))
    w.writeheader()
    w.writerows(summary)
    atomic_write_text(out / "results.csv", buf.getvalue())
    atomic_write_text(out / "results.md", results_md(summary, args))
    plot(rows, models, out / "results.png")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", default="runs/twin-experiment")
    p.add_argument("--models", default="fusionloc,pointnet_pose,depth_posenet")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--frames-per-sequence", type=int, default=750, help="planned frames per walk (one tour)")
    p.add_argument("--every", type=int, default=10, help="keep every N-th pose of the training walks")
    p.add_argument("--jitter", default="0.2m,15deg", help="twin views: the perturbation of the training poses")
    p.add_argument("--test-path-scale", type=float, default=None,
                   help="the test walk follows the room's tour scaled by this about its centre (e.g. 0.5: an "
                        "inner loop), a path the training walks do not take; default: the tour itself")
    p.add_argument("--test-jitter", default=None,
                   help="move every pose of the test walk by such a perturbation (e.g. 0.4m,25deg), so that "
                        "it strays further from the tour than the training walks; default: the plain walk")
    p.add_argument("--copies", type=int, default=4)
    p.add_argument("--extra-ratio", type=float, default=0.5)
    p.add_argument("--epochs", type=int, default=40, help="real + twin epochs; real only gets the same steps")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--data-seed", type=int, default=1)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    check_models(models)
    if not 0.0 < args.extra_ratio < 1.0:
        p.error(f"--extra-ratio {args.extra_ratio}: expected a share between 0 and 1")
    import torch
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    real, views = build_data(args, out)
    rows = run_all(args, out, real, views, models)
    write_results(out, rows, models, args)
    print((out / "results.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
