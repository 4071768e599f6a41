"""Does the validation set pick a checkpoint that is good on the test split?

    python examples/selection_check.py --data DIR --out RUNDIR [--model pointnet_pose] [--epochs 12]
        [--lr-schedule constant|cosine]

Trains `--model` at the demo's recipe (`fusionloc demo`: 512 points through the small PointNet++,
ResNet18 at 64 px, Adam 1e-3, batch 32, at most 600 evenly spaced training frames), validating
every epoch on the held-out training frames (`fusionloc.training.splits`), and keeps every
epoch's checkpoint. Then every one of them is evaluated on the test split - for this check
only, never to select anything - and the checkpoint the validation picked (best.pt) is compared
with the best of them: the check passes when best.pt's test median translation error is within
`--tolerance` (15 %) of the lowest. `--lr-schedule cosine` trains with the rate falling from the
recipe's 1e-3 to 0 over `--epochs` instead of the recipe's constant rate (a run folder keeps its
schedule: resuming it with the other is refused).

Writes OUT/selection.{md,json,png} and OUT/<model>/seed<k>/ (the run, epoch-NNN.pt links,
eval_epoch-NNN/). Resumable.
"""

from __future__ import annotations

import argparse
import csv
import logging
import os
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fusionloc.evaluation.evaluate import EvalConfig, evaluate  # noqa: E402
from fusionloc.evaluation.inference import resolve_device  # noqa: E402
from fusionloc.evaluation.report import read_metrics  # noqa: E402
from fusionloc.experiments.demo import DemoConfig, demo_train_config  # noqa: E402
from fusionloc.experiments.runs import check_models  # noqa: E402
from fusionloc.experiments.study_results import mean_ci  # noqa: E402
from fusionloc.models.checkpoint import load_checkpoint  # noqa: E402
from fusionloc.training.runlog import existing_run_files  # noqa: E402
from fusionloc.training.train import Trainer  # noqa: E402
from simloc.format import atomic_write_json, atomic_write_text  # noqa: E402

log = logging.getLogger("selection_check")


class KeepingTrainer(Trainer):
    """A Trainer that keeps every epoch's checkpoint as a hard link epoch-NNN.pt (last.pt is
    replaced atomically, so each link keeps its epoch's file)."""

    def save(self, epoch, row, metrics, improved):
        super().save(epoch, row, metrics, improved)
        keep = self.out / f"epoch-{epoch + 1:03d}.pt"
        tmp = keep.with_name(keep.name + ".tmp")
        tmp.unlink(missing_ok=True)
        os.link(self.out / "last.pt", tmp)
        os.replace(tmp, keep)


def train_keeping(data: Path, model: str, seed: int, run: Path, args) -> None:
    cfg = demo_train_config(DemoConfig(seed=seed, epochs=args.epochs, workers=0, device=args.device,
                                       progress=not args.no_progress, train_frames=args.max_train_frames))
    cfg.data, cfg.model, cfg.out, cfg.val_every, cfg.max_val_frames = str(data), model, str(run), 1, None
    cfg.lr_schedule = args.lr_schedule
    done = int(load_checkpoint(run / "last.pt")["epoch"]) + 1 if (run / "last.pt").is_file() else 0
    if done >= args.epochs:
        return
    cfg.resume = done > 0
    cfg.force = not cfg.resume and set(existing_run_files(run)) <= {"config.json", "metrics.csv", "tensorboard"}
    KeepingTrainer(cfg, resolve_device(args.device)).build().run()


def check_seed(data: Path, model: str, seed: int, run: Path, args) -> dict:
    train_keeping(data, model, seed, run, args)
    val = {}
    with open(run / "metrics.csv", newline="") as f:
        for r in csv.DictReader(f):
            if r.get("val_median_translation_m"):
                val[int(r["epoch"])] = float(r["val_median_translation_m"])
    test = {}
    for e in range(1, args.epochs + 1):
        out = run / f"eval_epoch-{e:03d}"
        m = (read_metrics(out / "metrics.json") if (out / "metrics.json").is_file() else
             evaluate(EvalConfig(data=str(data), checkpoint=str(run / f"epoch-{e:03d}.pt"), split="test",
                                 out=str(out), device=args.device, workers=0, progress=not args.no_progress,
                                 figures=False)))  # one evaluation per epoch: its metrics, not its figures
        test[e] = {"median_translation_m": m["median_translation_m"], "median_rotation_deg": m["median_rotation_deg"],
                   "floor_m": m["baseline_mean_position_median_translation_m"]}
    picked = int(read_metrics_json(run / "best.json")["epoch"])
    best_e = min(test, key=lambda e: test[e]["median_translation_m"])
    ratio = test[picked]["median_translation_m"] / test[best_e]["median_translation_m"]
    common = sorted(set(val) & set(test))
    rho = float(spearmanr([val[e] for e in common], [test[e]["median_translation_m"] for e in common])[0])
    return {"model": model, "seed": seed, "picked_epoch": picked, "val_test_spearman": rho,
            "picked_test_median_translation_m": test[picked]["median_translation_m"],
            "best_test_epoch": best_e, "best_test_median_translation_m": test[best_e]["median_translation_m"],
            "last_test_median_translation_m": test[args.epochs]["median_translation_m"],
            "ratio": ratio, "within_tolerance": bool(ratio <= 1 + args.tolerance),
            "val_median_translation_m": val, "test": test,
            "validation": read_metrics_json(run / "config.json")["validation"]}


def read_metrics_json(path: Path) -> dict:
    import json
    return json.loads(Path(path).read_text())


def write_outputs(out: Path, rows: list[dict], args) -> None:
    atomic_write_json(out / "selection.json", {"config": vars(args), "rows": rows})
    v = rows[0]["validation"]
    lines = ["# Does the validation set pick a good checkpoint?", "",
             f"Data `{args.data}`, {args.model}, {args.epochs} epochs at the demo's recipe "
             + ("(constant learning rate)" if args.lr_schedule == "constant" else
                "with the learning rate falling from 1e-3 to 0 (cosine)") + ", validated every "
             f"epoch on: {v['description']}. Every epoch's checkpoint evaluated on the test split (for this "
             f"check only). Pass: best.pt within {100 * args.tolerance:.0f} % of the best of them.", "",
             "| seed | picked epoch | its test median (m) | best epoch on test | its test median (m) | "
             "ratio | last.pt (m) | pass | rank correlation validation-test |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['picked_epoch']} | {r['picked_test_median_translation_m']:.3f} | "
                     f"{r['best_test_epoch']} | {r['best_test_median_translation_m']:.3f} | {r['ratio']:.3f} | "
                     f"{r['last_test_median_translation_m']:.3f} | {'yes' if r['within_tolerance'] else 'no'} | "
                     f"{r['val_test_spearman']:.2f} |")
    m, h, n = mean_ci([r["ratio"] for r in rows])
    lines += ["", f"Ratio over the seeds: {m:.3f}" + (f" ± {h:.3f} (95 % interval, n = {n})" if np.isfinite(h) else "")
              + f"; floor (mean training position) {rows[0]['test'][1]['floor_m']:.3f} m. Rank correlation: "
              "Spearman's, over the epochs, between the validation and the test median translation.", ""]
    atomic_write_text(out / "selection.md", "\n".join(lines))
    plot(rows, out / "selection.png", args)


def plot(rows: list[dict], path: Path, args) -> None:
    """Per seed: test median translation per epoch's checkpoint (solid) and the validation
    median (dashed); the picked epoch circled; the floor dotted."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for r, c in zip(rows, ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")):
        e = sorted(r["test"])
        ax.plot(e, [r["test"][k]["median_translation_m"] for k in e], "-o", color=c, ms=3,
                label=f"seed {r['seed']}: test")
        ve = sorted(r["val_median_translation_m"])
        ax.plot(ve, [r["val_median_translation_m"][k] for k in ve], "--", color=c, lw=1,
                label=f"seed {r['seed']}: validation")
        ax.plot(r["picked_epoch"], r["picked_test_median_translation_m"], "o", ms=11, mfc="none", color=c)
    ax.axhline(rows[0]["test"][1]["floor_m"], color="k", ls=":", lw=1, label="mean position (test)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("median translation error (m)")
    ax.set_ylim(0, None)
    rate = "" if args.lr_schedule == "constant" else f", {args.lr_schedule} rate"
    ax.set_title(f"{args.model}{rate}: every epoch's checkpoint on the test split (circled: best.pt)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--model", default="pointnet_pose")
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--max-train-frames", type=int, default=600)
    p.add_argument("--tolerance", type=float, default=0.15)
    p.add_argument("--lr-schedule", choices=["constant", "cosine"], default="constant",
                   help="the recipe's constant rate, or one falling to 0 over --epochs")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    check_models([args.model], "--model")
    import torch
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for s in sorted({int(x) for x in args.seeds.split(",") if x.strip()}):
        rows.append(check_seed(Path(args.data), args.model, s, out / args.model / f"seed{s}", args))
        write_outputs(out, rows, args)
        log.info("seed %d: picked epoch %d (%.3f m on test), best on test epoch %d (%.3f m): ratio %.3f", s,
                 rows[-1]["picked_epoch"], rows[-1]["picked_test_median_translation_m"], rows[-1]["best_test_epoch"],
                 rows[-1]["best_test_median_translation_m"], rows[-1]["ratio"])
    print((out / "selection.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
