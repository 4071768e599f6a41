"""The regressors and ICP on a real recording in the 7-Scenes layout, honestly measured.

    python examples/real_recording.py --data DIR --out RUNDIR [--seeds 0,1,2] [--models ...]

What it runs (docs/real-recording.md has what it measured on 7-Scenes `redkitchen`):

1. Real only, at the demo's recipe (`fusionloc demo`: ResNet18 at 64 px, 512 points through the
   small PointNet++, theta 512, Adam 1e-3, batch 32, random initialisation) on the training split,
   tested on the test split, seeds `--seeds`. Budgets are counted in optimisation steps, in units
   of the demo's (its 30 epochs of 600 frames in batches of 32: 540 steps). Each (model, seed) is
   one run, stopped at every budget of its ladder and resumed from there: at every stop its last.pt
   is evaluated on the test split (the learning curve: test error against steps, never used to
   select anything) and so is its best.pt, selected on the held-out training frames among the
   epochs run so far (`fusionloc.training.splits`) - what a run with that budget returns. The
   mean training position (the floor to beat) comes with every evaluation.
2. ICP against the twin: the twin is fused from the training frames (`simloc reconstruct`) unless
   `--twin` names one; at the `--icp-budgets` stops best.pt is evaluated with `--refine icp
   --map TWIN` (share within 5 cm / 5 deg, the median error of those, the ICP time per frame).

Writes OUT/curve.{csv,json,png} (every stop of every run), OUT/results.{md,csv,json,png}
(mean and 95 % interval over the seeds per model and budget) and the run folders
OUT/runs/<model>/seed<k>/ (with steps-<N>/ per stop: links to that stop's best.pt and last.pt,
eval_test[_icp]/ and eval_test_last/). Resumable: a finished stop is skipped, an interrupted
run continues from its last.pt.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import logging
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fusionloc.data.reader import SevenScenesReader  # noqa: E402
from fusionloc.errors import FusionlocError  # noqa: E402
from fusionloc.evaluation.evaluate import EvalConfig, evaluate  # noqa: E402
from fusionloc.evaluation.report import read_metrics  # noqa: E402
from fusionloc.experiments.demo import DemoConfig, demo_train_config  # noqa: E402
from fusionloc.experiments.runs import check_models  # noqa: E402
from fusionloc.experiments.study_results import mean_ci  # noqa: E402
from fusionloc.models.checkpoint import load_checkpoint  # noqa: E402
from fusionloc.training.runlog import existing_run_files  # noqa: E402
from fusionloc.training.splits import validation_split  # noqa: E402
from fusionloc.training.train import TrainConfig, train  # noqa: E402
from simloc.format import atomic_write_json, atomic_write_text  # noqa: E402

log = logging.getLogger("real_recording")
METRICS = [("median_translation_m", "median translation (m)", "{:.3f}"),
           ("median_rotation_deg", "median rotation (deg)", "{:.1f}"),
           ("within_25cm_25deg", "share within 25 cm / 25 deg", "{:.2f}")]
ICP_METRICS = [("refined_within_5cm_5deg", "share within 5 cm / 5 deg after ICP", "{:.2f}"),
               ("refined_success_median_translation_m", "median translation of those (m)", "{:.4f}"),
               ("refined_success_median_rotation_deg", "median rotation of those (deg)", "{:.2f}"),
               ("refine_cpu_ms_per_frame", "ICP alone (CPU ms / frame)", "{:.0f}"),
               ("refine_ms_per_frame", "ICP alone (wall ms / frame)", "{:.0f}")]


def demo_steps() -> int:
    """The demo's optimisation budget: epochs x full batches of its training frames."""
    d = DemoConfig()
    return d.epochs * (d.train_frames // d.batch_size)


def floats(text: str, flag: str) -> list[float]:
    try:
        v = sorted({float(x) for x in text.split(",") if x.strip()})
    except ValueError:
        raise SystemExit(f"{flag} {text!r}: expected comma-separated numbers, e.g. 1,3") from None
    if not v or v[0] <= 0:
        raise SystemExit(f"{flag} {text!r}: expected positive multiples of the demo's steps")
    return v


def base_config(args, seed: int) -> TrainConfig:
    """The demo's recipe with this run's seed, threads-free (set once per process)."""
    cfg = demo_train_config(DemoConfig(seed=seed, device=args.device, workers=0,
                                       progress=not args.no_progress, train_frames=args.max_train_frames))
    cfg.max_val_frames = None
    return cfg


def steps_per_epoch(data: Path, cfg: TrainConfig) -> tuple[int, int]:
    """(optimisation steps per epoch, training frames) as the trainer will see them."""
    reader = SevenScenesReader(data, "train")
    tr, _, _ = validation_split(reader, cfg.val_split, cfg.val_fraction, cfg.max_train_frames, None)
    n, b = len(tr), cfg.batch_size
    return (n // b if n >= 2 * b else math.ceil(n / b)), n


def stops(multiples: list[float], per_epoch: int) -> list[tuple[float, int]]:
    """[(multiple of the demo's steps, epochs)], one per distinct epoch count."""
    out, seen = [], set()
    for m in multiples:
        e = max(1, int(round(m * demo_steps() / per_epoch)))
        if e not in seen:
            seen.add(e)
            out.append((m, e))
    return out


def last_epoch(run: Path) -> int:
    """Epochs finished in `run` (0 without a last.pt)."""
    if not (run / "last.pt").is_file():
        return 0
    return int(load_checkpoint(run / "last.pt")["epoch"]) + 1


def train_to(data: Path, model: str, cfg: TrainConfig, run: Path, epochs: int) -> None:
    """Train (or resume) `run` until it has `epochs` epochs."""
    done = last_epoch(run)
    if done >= epochs:
        return
    cfg.data, cfg.model, cfg.out, cfg.epochs = str(data), model, str(run), epochs
    cfg.resume = done > 0
    cfg.force = not cfg.resume and set(existing_run_files(run)) <= {"config.json", "metrics.csv", "tensorboard"}
    train(cfg)


def link(src: Path, dst: Path) -> None:
    """dst as a hard link to src (a copy where links fail); training replaces src atomically,
    so the link keeps this stop's checkpoint."""
    tmp = dst.with_name(dst.name + ".tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:
        import shutil
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def run_stop(data: Path, model: str, seed: int, run: Path, multiple: float, epochs: int, per_epoch: int,
             icp: bool, twin: Path | None, args) -> dict:
    """One stop of one run: train to `epochs`, keep its checkpoints, evaluate them; one curve row."""
    stop = run / f"steps-{epochs * per_epoch:05d}"
    row_file = stop / "row.json"
    if row_file.is_file():
        return json.loads(row_file.read_text())
    t0 = time.time()
    if not (stop / "last.pt").is_file():
        done = last_epoch(run)
        if done > epochs:
            raise FusionlocError(f"{run}: trained to epoch {done}, past the stop at epoch {epochs} whose "
                                 f"checkpoints were not kept; delete {run} to run it again")
        train_to(data, model, base_config(args, seed), run, epochs)
        stop.mkdir(parents=True, exist_ok=True)
        link(run / "best.pt", stop / "best.pt")
        link(run / "last.pt", stop / "last.pt")
    train_s = time.time() - t0
    ev = dict(data=str(data), split="test", device=args.device, workers=0, progress=not args.no_progress)
    last = _evaluate(EvalConfig(checkpoint=str(stop / "last.pt"), out=str(stop / "eval_test_last"), **ev))
    if icp:
        best = _evaluate(EvalConfig(checkpoint=str(stop / "best.pt"), out=str(stop / "eval_test_icp"),
                                    refine="icp", map=str(twin), **ev))
    else:
        best = _evaluate(EvalConfig(checkpoint=str(stop / "best.pt"), out=str(stop / "eval_test"), **ev))
    row = {"model": model, "seed": seed, "multiple": multiple, "epochs": epochs,
           "steps": epochs * per_epoch, "best_epoch": best["epoch"],
           "floor_mean_position_m": best["baseline_mean_position_median_translation_m"],
           "test_frames": best["frames"], "run": str(stop),
           **{f"last_{k}": last.get(k) for k, _, _ in METRICS},
           **{f"best_{k}": best.get(k) for k, _, _ in METRICS},
           **({f"best_{k}": best.get(k) for k, _, _ in ICP_METRICS} if icp else {}),
           "wall_s": round(time.time() - t0, 1), "train_s": round(train_s, 1)}
    val = _best_validation(run, best["epoch"])
    row["best_val_median_translation_m"] = val
    atomic_write_json(row_file, row)
    return row


def _evaluate(cfg: EvalConfig) -> dict:
    done = Path(cfg.out) / "metrics.json"
    return read_metrics(done) if done.is_file() else evaluate(cfg)


def _best_validation(run: Path, epoch: int) -> float | None:
    with open(run / "metrics.csv", newline="") as f:
        for r in csv.DictReader(f):
            if int(r["epoch"]) == epoch and r.get("val_median_translation_m"):
                return float(r["val_median_translation_m"])
    return None


def make_twin(data: Path, out: Path) -> Path:
    """The twin fused from the training frames (simloc reconstruct, in a child process)."""
    twin = out / "twin" / "twin.ply"
    if twin.is_file() and twin.with_suffix(".json").is_file():
        return twin
    twin.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "simloc", "reconstruct", "--data", str(data), "--out", str(twin),
           "--split", "train", "--no-progress", "--force"]
    log.info("$ %s", " ".join(cmd[1:]))
    subprocess.run(cmd, check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    return twin


# ---- tables and figures ----------------------------------------------------------------------

def summarise(rows: list[dict], budgets: list[float]) -> list[dict]:
    """Per model and budget (a multiple of the demo's steps): mean, 95 % interval and n over seeds."""
    out = []
    models = list(dict.fromkeys(r["model"] for r in rows))
    for model in models:
        for m in budgets:
            sel = [r for r in rows if r["model"] == model and abs(r["multiple"] - m) < 1e-9]
            if not sel:
                continue
            rec = {"model": model, "multiple": m, "steps": sel[0]["steps"], "seeds": len(sel),
                   "seed_list": ",".join(str(r["seed"]) for r in sel)}
            keys = [f"{c}_{k}" for c in ("best", "last") for k, _, _ in METRICS]
            keys += [f"best_{k}" for k, _, _ in ICP_METRICS] + ["floor_mean_position_m"]
            for key in keys:
                v = [r.get(key) for r in sel]
                mean, half, n = mean_ci([x for x in v if x is not None])
                rec[key], rec[f"{key}_ci95"], rec[f"{key}_n"] = mean, half, n
            out.append(rec)
    return out


def _pm(m, h, f) -> str:
    if m is None or not np.isfinite(m):
        return "-"
    return f.format(m) + ("" if h is None or not np.isfinite(h) else f" ± {f.format(h)}")


def results_md(summary: list[dict], meta: dict) -> str:
    lines = ["# A real recording: real only, then ICP against its twin", "",
             f"Data: `{meta['data']}` (train: {meta['train_frames']} frames after the held-out validation "
             f"blocks; test: {meta['test_frames']} frames). Budget: multiples of the demo's {demo_steps()} "
             f"optimisation steps (batch {meta['batch_size']}, {meta['steps_per_epoch']} steps per epoch here). "
             "Each cell: mean ± half-width of the 95 % interval (Student t) over the seeds (n in the last "
             "column; no interval with one seed). best.pt: selected on the held-out training frames "
             "(spread blocks) among the epochs of that budget; last.pt: the last epoch of that budget.", "",
             f"Floor (always answering the mean training position): median "
             f"{meta['floor_m']:.3f} m.", ""]
    for ckpt in ("best", "last"):
        lines += [f"## {ckpt}.pt on the test split", "",
                  "| model | budget (steps) | " + " | ".join(t for _, t, _ in METRICS) + " | seeds |",
                  "|---|---|" + "---|" * len(METRICS) + "---|"]
        for r in summary:
            cells = [_pm(r[f"{ckpt}_{k}"], r[f"{ckpt}_{k}_ci95"], f) for k, _, f in METRICS]
            lines.append(f"| {r['model']} | {r['multiple']:g}x ({r['steps']}) | " + " | ".join(cells)
                         + f" | {r['seed_list']} |")
        lines.append("")
    icp = [r for r in summary if r.get("best_refined_within_5cm_5deg_n")]
    if icp:
        lines += ["## best.pt + ICP against the twin", "",
                  "| model | budget (steps) | " + " | ".join(t for _, t, _ in ICP_METRICS) + " | seeds |",
                  "|---|---|" + "---|" * len(ICP_METRICS) + "---|"]
        for r in icp:
            cells = [_pm(r[f"best_{k}"], r[f"best_{k}_ci95"], f) for k, _, f in ICP_METRICS]
            lines.append(f"| {r['model']} | {r['multiple']:g}x ({r['steps']}) | " + " | ".join(cells)
                         + f" | {r['seed_list']} |")
        lines += ["", "The ground truth is a tracked estimate: below about a centimetre the precision "
                  "measures the labels as much as the method.", ""]
    return "\n".join(lines)


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def plot_curve(rows: list[dict], path: Path) -> None:
    """Test error against optimisation steps: last.pt per seed (thin lines: one run, in order of
    steps), best.pt at each stop (markers), the mean-position floor (dashed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = list(dict.fromkeys(r["model"] for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    colours = dict(zip(models, ("tab:blue", "tab:orange", "tab:green", "tab:red")))
    for ax, (key, title, _) in zip(axes, METRICS[:2]):
        top = max(max(r[f"last_{key}"], r[f"best_{key}"]) for r in rows)
        for model in models:
            for seed in sorted({r["seed"] for r in rows if r["model"] == model}):
                sel = sorted((r for r in rows if r["model"] == model and r["seed"] == seed),
                             key=lambda r: r["steps"])
                x = [r["steps"] for r in sel]
                ax.plot(x, [r[f"last_{key}"] for r in sel], "-", color=colours[model], lw=1, alpha=0.8,
                        label=f"{model} last.pt" if seed == min(r["seed"] for r in rows if r["model"] == model)
                        else None)
                first = seed == min(r["seed"] for r in rows if r["model"] == model)
                ax.plot(x, [r[f"best_{key}"] for r in sel], "x", color=colours[model], ms=6,
                        label=f"{model} best.pt (held-out)" if first else None)
                ve, vv = _validation_curve(Path(sel[-1]["run"]).parent, key)
                per_epoch = sel[-1]["steps"] / sel[-1]["epochs"]
                ax.plot(np.asarray(ve) * per_epoch, vv, "-.", color=colours[model], lw=0.8, alpha=0.7,
                        label=f"{model} validation (held-out blocks)" if first else None)
                top = max(top, *vv) if vv else top
        if key == "median_translation_m":
            floor = float(np.median([r["floor_mean_position_m"] for r in rows]))
            ax.axhline(floor, color="k", ls="--", lw=1, label=f"mean position ({floor:.2f} m)")
            top = max(top, floor)
        ax.set_ylim(0, 1.08 * top)
        ax.axvline(demo_steps(), color="grey", ls=":", lw=1)
        ax.set_xscale("log")
        ticks = sorted({r["steps"] for r in rows})
        ax.set_xticks(ticks, [str(t) for t in ticks], fontsize=8)
        ax.minorticks_off()
        ax.set_xlabel("optimisation steps (dotted: the demo's budget)")
        ax.set_ylabel(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower left")
    fig.suptitle("Real only: test error (last.pt, best.pt) and validation error against optimisation steps")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _validation_curve(run: Path, key: str) -> tuple[list[int], list[float]]:
    """(epochs, validation `key`) of a run's metrics.csv (validated epochs only)."""
    epochs, vals = [], []
    with open(run / "metrics.csv", newline="") as f:
        for r in csv.DictReader(f):
            if r.get(f"val_{key}"):
                epochs.append(int(r["epoch"]))
                vals.append(float(r[f"val_{key}"]))
    return epochs, vals


def plot_results(summary: list[dict], rows: list[dict], path: Path) -> None:
    """best.pt per model and budget: seeds as dots, mean and 95 % interval as bar and whiskers;
    the floor dashed; the share within 5 cm / 5 deg after ICP where measured."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    icp = [r for r in summary if r.get("best_refined_within_5cm_5deg_n")]
    panels = [("best_median_translation_m", "best.pt median translation (m)", summary)]
    if icp:
        panels.append(("best_refined_within_5cm_5deg", "share within 5 cm / 5 deg after ICP", icp))
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.2), squeeze=False)
    for ax, (key, title, recs) in zip(axes[0], panels):
        labels = [f"{r['model']}\n{r['multiple']:g}x" for r in recs]
        for i, r in enumerate(recs):
            ax.bar(i, r[key], width=0.6, color="tab:blue", alpha=0.35)
            if np.isfinite(r[f"{key}_ci95"]):
                ax.errorbar(i, r[key], yerr=r[f"{key}_ci95"], color="k", capsize=4, ls="none")
            v = [x[key] for x in rows if x["model"] == r["model"] and abs(x["multiple"] - r["multiple"]) < 1e-9
                 and x.get(key) is not None]
            ax.plot(np.full(len(v), i), v, "o", color="tab:blue", ms=4)
        if key == "best_median_translation_m":
            floor = float(np.median([r["floor_mean_position_m"] for r in rows]))
            ax.axhline(floor, color="k", ls="--", lw=1, label=f"mean position ({floor:.2f} m)")
            top = max([floor] + [x[key] for x in rows if x.get(key) is not None]
                      + [r[key] + r[f"{key}_ci95"] for r in recs if np.isfinite(r[f"{key}_ci95"])])
            ax.set_ylim(0, 1.25 * top)  # headroom: the legend sits above the floor
            ax.legend(fontsize=8, loc="upper right")
        else:  # a share: the axis to 1, or to the top of a wider interval
            ax.set_ylim(0, max([1.0] + [1.05 * (r[key] + r[f"{key}_ci95"]) for r in recs
                                        if np.isfinite(r[f"{key}_ci95"])]))
        ax.set_xlim(-0.7, len(recs) - 0.3)
        ax.set_xticks(range(len(recs)), labels, fontsize=8)
        ax.set_ylabel(title)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def collect_rows(out: Path) -> list[dict]:
    """Every finished stop under OUT/runs (of this process and of others sharing OUT), in order."""
    rows = [json.loads(f.read_text()) for f in sorted((out / "runs").glob("*/seed*/steps-*/row.json"))]
    return sorted(rows, key=lambda r: (r["model"], r["seed"], r["steps"]))


def write_outputs(out: Path, budgets: list[float], meta: dict) -> None:
    rows = collect_rows(out)
    if not rows:
        return
    meta = {**meta, "test_frames": rows[-1]["test_frames"], "floor_m": rows[-1]["floor_mean_position_m"]}
    atomic_write_json(out / "curve.json", {"meta": meta, "rows": rows})
    _write_csv(out / "curve.csv", rows)
    summary = summarise(rows, budgets)
    if summary:
        atomic_write_json(out / "results.json", {"meta": meta, "summary": summary})
        _write_csv(out / "results.csv", summary)
        atomic_write_text(out / "results.md", results_md(summary, meta))
        plot_results(summary, rows, out / "results.png")
    plot_curve(rows, out / "curve.png")


def _write_csv(path: Path, rows: list[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", required=True, help="a recording in the 7-Scenes layout")
    p.add_argument("--out", required=True, help="run folder (resumable)")
    p.add_argument("--models", default="pointnet_pose,fusionloc,depth_posenet")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--curve-model", default="pointnet_pose",
                   help="the model whose runs stop at every --curve budget")
    p.add_argument("--curve", default="0.25,0.5,1,2,3,5,7,10",
                   help="learning-curve stops, multiples of the demo's optimisation steps")
    p.add_argument("--budgets", default="1,3", help="stops of every model (multiples of the demo's steps)")
    p.add_argument("--icp-budgets", default="1,3", help="stops whose best.pt is also refined by ICP ('' for none)")
    p.add_argument("--twin", default=None, help="twin mesh (default: fused from the training frames)")
    p.add_argument("--max-train-frames", type=int, default=None)
    p.add_argument("--order", choices=["seed", "model"], default="seed",
                   help="seed: every model at seed 0, then seed 1, ...; model: all seeds of one model first")
    p.add_argument("--collect", action="store_true",
                   help="only rebuild the tables and figures from the finished stops under --out")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    data, out = Path(args.data), Path(args.out)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    check_models(models)
    try:
        seeds = sorted({int(s) for s in args.seeds.split(",") if s.strip()})
    except ValueError:
        raise SystemExit(f"--seeds {args.seeds!r}: expected comma-separated integers") from None
    curve, budgets = floats(args.curve, "--curve"), floats(args.budgets, "--budgets")
    icp_budgets = floats(args.icp_budgets, "--icp-budgets") if args.icp_budgets.strip() else []
    SevenScenesReader(data, "test")  # the test split reads, before anything runs
    import torch
    torch.set_num_threads(args.threads)
    out.mkdir(parents=True, exist_ok=True)
    twin = make_twin(data, out) if args.twin is None and icp_budgets else (Path(args.twin) if args.twin else None)
    per_epoch, n_train = steps_per_epoch(data, base_config(args, 0))
    jobs = [(m, s) for s in seeds for m in models] if args.order == "seed" else \
        [(m, s) for m in models for s in seeds]
    meta = {"data": str(data), "train_frames": n_train, "steps_per_epoch": per_epoch, "batch_size": 32,
            "demo_steps": demo_steps(), "threads": args.threads}
    if args.collect:
        write_outputs(out, budgets, meta)
        jobs = []
    for model, seed in jobs:
        ladder = sorted(set(budgets) | (set(curve) if model == args.curve_model else set()))
        run = out / "runs" / model / f"seed{seed}"
        for multiple, epochs in stops(ladder, per_epoch):
            icp = any(abs(multiple - b) < 1e-9 for b in icp_budgets)
            row = run_stop(data, model, seed, run, multiple, epochs, per_epoch, icp, twin, args)
            write_outputs(out, budgets, meta)
            log.info("%s seed %d, %d steps: last.pt %.3f m, best.pt %.3f m (floor %.3f m)", model, seed,
                     row["steps"], row["last_median_translation_m"], row["best_median_translation_m"],
                     row["floor_mean_position_m"])
    print((out / "results.md").read_text() if (out / "results.md").is_file() else "no budget row yet")
    return 0


if __name__ == "__main__":
    sys.exit(main())
