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

3. With the twin's views (`--views DIR`: `simloc render --scene TWIN.ply --poses free-space`),
   `--variants real,real+twin,twin,twin-then-real` trains each variant at the same budgets in
   optimisation steps (fusionloc.experiments.real_variants says what each trains on):
   - real+twin: the real frames plus the views in a share `--extra-ratio` of every batch (default
     15 of 32: 17 real frames and 15 views per batch, so that 350 real frames make 20 steps);
   - twin: the views only; best.pt is selected on the real held-out validation blocks; no real
     frame is trained on;
   - twin-then-real: the twin run's last.pt after `--twin-phase` of the budget (default half),
     then the real frames for the rest (`--init`); the steps of both phases add up to the budget.
   Every variant is evaluated on the same real test split, and the tables add the change of each
   variant against real only, paired by seed, with its interval.
4. `--lr-schedule cosine` lets the learning rate fall from the recipe's 1e-3 to 0 over each run
   (torch's CosineAnnealingLR over the run's epochs) instead of keeping it constant. Its stops
   would then sit at different points of one schedule, so a cosine run has one stop: `--budgets`
   (and `--curve` for the curve model's seeds) name the same single budget, and a run folder
   trained with the other schedule is refused. The rows and tables say which schedule ran.
5. `--color-jitter S` scales every training colour crop's brightness, contrast and saturation by
   factors drawn from [1-S, 1+S] (`fusionloc train --color-jitter`), for real frames and views
   alike; validation and test frames are never jittered. One value per run folder; the rows and
   tables mark it (`jitter S`).

Writes OUT/curve.{csv,json,png} (every stop of every run), OUT/results.{md,csv,json,png}
(mean and 95 % interval over the seeds per variant, model and budget; OUT/paired.csv the paired
changes) and the run folders OUT/runs/<model>/seed<k>/ for real only, OUT/runs/<variant>/<model>/
seed<k>/ for the others (twin-then-real: one folder per budget, twin-<steps of the twin phase>/),
with steps-<N>/ per stop: links to that stop's best.pt and last.pt, eval_test[_icp]/ and
eval_test_last/. Resumable: a finished stop is skipped, an interrupted run continues from its
last.pt. `--collect --publish DIR --session S` merges OUT's rows, as session S, into tables
published in DIR (docs/real) whose run folders are gone, keeping DIR's rows of other sessions.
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
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fusionloc.commands.cli import numeric  # noqa: E402
from fusionloc.data import extra  # noqa: E402
from fusionloc.data.reader import SevenScenesReader  # noqa: E402
from fusionloc.errors import FusionlocError  # noqa: E402
from fusionloc.evaluation.evaluate import EvalConfig, evaluate  # noqa: E402
from fusionloc.evaluation.report import read_metrics  # noqa: E402
from fusionloc.experiments import real_variants as rv  # noqa: E402
from fusionloc.experiments.demo import DemoConfig, demo_train_config  # noqa: E402
from fusionloc.experiments.runs import check_models  # noqa: E402
from fusionloc.experiments.study_results import mean_ci  # noqa: E402
from fusionloc.models.checkpoint import load_checkpoint  # noqa: E402
from fusionloc.training.runlog import existing_run_files  # noqa: E402
from fusionloc.training.splits import validation_split  # noqa: E402
from fusionloc.training.train import TrainConfig, train  # noqa: E402
from simloc.format import atomic_write_json, atomic_write_text  # noqa: E402
from simloc.format.atomic import link_or_copy  # noqa: E402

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
    cfg.lr_schedule = args.lr_schedule
    cfg.data_config.image.color_jitter = args.color_jitter
    return cfg


def check_recipe(run: Path, args) -> None:
    """A run folder resumes only with the schedule and colour jitter it was trained with."""
    conf = run / "config.json"
    if not conf.is_file():
        return
    try:
        c = json.loads(conf.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise FusionlocError(f"{conf}: unreadable ({e}); delete {run} to run it again") from None
    had = c.get("lr_schedule", "constant")
    if had != args.lr_schedule:
        raise FusionlocError(f"{conf}: lr_schedule is {had!r}, but this command asks for --lr-schedule "
                             f"{args.lr_schedule}; give another --out (one schedule per run folder)")
    jitter = float(c.get("data_config", {}).get("image", {}).get("color_jitter", 0.0))
    if jitter != args.color_jitter:
        raise FusionlocError(f"{conf}: color_jitter is {jitter:g}, but this command asks for --color-jitter "
                             f"{args.color_jitter:g}; give another --out (one recipe per run folder)")


def steps_per_epoch(data: Path, cfg: TrainConfig) -> tuple[int, int]:
    """(optimisation steps per epoch, training frames) of a real-only run as the trainer sees them."""
    reader = SevenScenesReader(data, "train")
    tr, _, _ = validation_split(reader, cfg.val_split, cfg.val_fraction, cfg.max_train_frames, None)
    return rv.plain_steps_per_epoch(len(tr), cfg.batch_size), len(tr)


def stops(multiples: list[float], per_epoch: int) -> list[tuple[float, int]]:
    """[(multiple of the demo's steps, epochs)], one per distinct epoch count."""
    out, seen = [], set()
    for m in multiples:
        e = rv.epochs_for(m * demo_steps(), per_epoch)
        if e not in seen:
            seen.add(e)
            out.append((m, e))
    return out


@dataclass(frozen=True)
class Arm:
    """One variant's training recipe: the --data its runs train on, the optimisation steps of one
    of their epochs, and the TrainConfig fields it sets beyond the demo's recipe."""

    variant: str
    data: Path
    per_epoch: int
    fields: dict = field(default_factory=dict)


def make_arms(args, data: Path, out: Path, variants: list[str]) -> tuple[dict[str, Arm], dict]:
    """The arms that `variants` need (twin-then-real needs the twin arm) and what the meta data
    says about them. Checks the views (world frame, camera) before anything trains."""
    cfg = base_config(args, 0)
    reader = SevenScenesReader(data, "train")
    tr, va, _ = validation_split(reader, cfg.val_split, cfg.val_fraction, cfg.max_train_frames, None)
    b = cfg.batch_size
    arms = {"real": Arm("real", data, rv.plain_steps_per_epoch(len(tr), b))}
    info = {"train_frames": len(tr), "validation_frames": len(va or [])}
    if set(variants) - {"real"}:
        if not args.views:
            raise FusionlocError(f"--variants {','.join(variants)}: the twin's views are needed: give --views DIR "
                                 "(simloc render --scene TWIN.ply --poses free-space)")
        views = Path(args.views)
        n_views = len(rv.check_views(data, views))
        info.update(views=str(views), views_frames=n_views)
        if "real+twin" in variants:
            extra.check_ratio_for_batch(args.extra_ratio, b)
            arms["real+twin"] = Arm("real+twin", data, rv.mixed_steps_per_epoch(len(tr), n_views, b, args.extra_ratio),
                                    {"extra_train": [str(views)], "extra_ratio": args.extra_ratio})
            info["extra_ratio"] = args.extra_ratio
        if {"twin", "twin-then-real"} & set(variants):
            if va is None:
                raise FusionlocError("--variants twin: needs held-out validation frames of the real training split")
            twin_data = rv.write_twin_data(data, views, out / "twin-only-data", va)
            arms["twin"] = Arm("twin", twin_data, rv.plain_steps_per_epoch(n_views, b),
                               {"val_split": "test", "test_split_is_validation": True,
                                "max_train_frames": None, "max_val_frames": None,
                                "pose_normalization": rv.real_normalization(data, tr)})
        if "twin-then-real" in variants:
            arms["twin-then-real"] = replace(arms["real"], variant="twin-then-real")
            info["twin_phase"] = args.twin_phase
    info["steps_per_epoch"] = arms["real"].per_epoch
    info["steps_per_epoch_by_variant"] = {k: a.per_epoch for k, a in arms.items()}
    info["val_every"] = {k: rv.val_every(a.per_epoch) for k, a in arms.items()}
    return arms, info


def run_dir(out: Path, variant: str, model: str, seed: int) -> Path:
    """OUT/runs/<model>/seed<k> for real only (as before variants), OUT/runs/<variant>/... else."""
    base = out / "runs" if variant == "real" else out / "runs" / variant
    return base / model / f"seed{seed}"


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


def run_stop(data: Path, model: str, seed: int, run: Path, multiple: float, epochs: int, per_epoch: int,
             icp: bool, twin: Path | None, args, arm: Arm | None = None, init: Path | None = None,
             steps_before: int = 0) -> dict:
    """One stop of one run: train to `epochs` (of `arm`, default real only; from `init` when
    given, whose `steps_before` steps count towards the stop), keep its checkpoints, evaluate them
    on `data`'s test split; one curve row."""
    arm = arm or Arm("real", data, per_epoch)
    steps = steps_before + epochs * per_epoch
    stop = run / f"steps-{steps:05d}"
    row_file = stop / "row.json"
    if row_file.is_file():
        return {**json.loads(row_file.read_text()), "cached": True}
    t0 = time.time()
    if not (stop / "last.pt").is_file():
        done = last_epoch(run)
        if done > epochs:
            raise FusionlocError(f"{run}: trained to epoch {done}, past the stop at epoch {epochs} whose "
                                 f"checkpoints were not kept; delete {run} to run it again")
        cfg = base_config(args, seed)
        for k, v in arm.fields.items():
            setattr(cfg, k, v)
        cfg.val_every = rv.val_every(per_epoch)
        cfg.init = str(init) if init is not None else None
        train_to(arm.data, model, cfg, run, epochs)
        stop.mkdir(parents=True, exist_ok=True)
        link_or_copy(run / "best.pt", stop / "best.pt")  # training replaces them atomically: the links
        link_or_copy(run / "last.pt", stop / "last.pt")  # keep this stop's checkpoints
    train_s = time.time() - t0
    ev = dict(data=str(data), split="test", device=args.device, workers=0, progress=not args.no_progress,
              figures=not args.no_figures)
    last = _evaluate(EvalConfig(checkpoint=str(stop / "last.pt"), out=str(stop / "eval_test_last"), **ev))
    if icp:
        best = _evaluate(EvalConfig(checkpoint=str(stop / "best.pt"), out=str(stop / "eval_test_icp"),
                                    refine="icp", map=str(twin), **ev))
    else:
        best = _evaluate(EvalConfig(checkpoint=str(stop / "best.pt"), out=str(stop / "eval_test"), **ev))
    row = {"model": model, "variant": arm.variant, "seed": seed, "multiple": multiple, "epochs": epochs,
           "lr_schedule": args.lr_schedule, "color_jitter": args.color_jitter,
           "steps": steps, "steps_before": steps_before, "steps_per_epoch": per_epoch,
           "init": str(init) if init is not None else None, "best_epoch": best["epoch"],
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

def variant_of(row: dict) -> str:
    """A row's variant (rows written before variants existed are real only)."""
    return row.get("variant") or "real"


def _groups(rows: list[dict]) -> list[tuple[str, str]]:
    """(variant, model) pairs in the rows, variants in VARIANTS order."""
    pairs = dict.fromkeys((variant_of(r), r["model"]) for r in rows)
    order = {v: i for i, v in enumerate(rv.VARIANTS)}
    return sorted(pairs, key=lambda p: (order.get(p[0], 99), p[1]))


def summarise(rows: list[dict], budgets: list[float]) -> list[dict]:
    """Per variant, model and budget (a multiple of the demo's steps): mean, 95 % interval and n
    over seeds."""
    out = []
    for variant, model in _groups(rows):
        for m in budgets:
            sel = [r for r in rows if r["model"] == model and variant_of(r) == variant
                   and abs(r["multiple"] - m) < 1e-9]
            if not sel:
                continue
            rec = {"variant": variant, "model": model, "multiple": m, "steps": sel[0]["steps"],
                   "steps_before": sel[0].get("steps_before", 0), "seeds": len(sel),
                   "lr_schedule": sel[0].get("lr_schedule", "constant"),
                   "color_jitter": sel[0].get("color_jitter", 0.0),
                   "seed_list": ",".join(str(r["seed"]) for r in sel)}
            keys = [f"{c}_{k}" for c in ("best", "last") for k, _, _ in METRICS]
            keys += [f"best_{k}" for k, _, _ in ICP_METRICS] + ["floor_mean_position_m"]
            for key in keys:
                v = [r.get(key) for r in sel]
                mean, half, n = mean_ci([x for x in v if x is not None])
                rec[key], rec[f"{key}_ci95"], rec[f"{key}_n"] = mean, half, n
            out.append(rec)
    return out


PAIRED = [("best_median_translation_m", "median translation (m)", "{:+.3f}", True),
          ("best_median_rotation_deg", "median rotation (deg)", "{:+.1f}", True),
          ("best_within_25cm_25deg", "share within 25 cm / 25 deg", "{:+.2f}", False),
          ("best_refined_within_5cm_5deg", "share within 5 cm / 5 deg after ICP", "{:+.2f}", False),
          ("last_median_translation_m", "last.pt median translation (m)", "{:+.3f}", True)]


def verdict(mean: float, half: float) -> str:
    """'lower' / 'higher' when the 95 % interval of a change excludes 0, else 'no difference'."""
    if not (np.isfinite(mean) and np.isfinite(half)):
        return "-"
    return "lower" if mean + half < 0 else "higher" if mean - half > 0 else "no difference"


def paired(rows: list[dict], budgets: list[float]) -> list[dict]:
    """Each variant against real only, per model, budget and metric: the change per seed (variant
    minus real, and relative to real for errors), paired by seed, its mean and 95 % interval."""
    out = []
    for variant, model in _groups(rows):
        if variant == "real":
            continue
        for m in budgets:
            base, var = _by_seed(rows, "real", model, m), _by_seed(rows, variant, model, m)
            seeds = sorted(set(base) & set(var))
            for key, title, _, relative in PAIRED:
                pairs = [(s, base[s].get(key), var[s].get(key)) for s in seeds]
                pairs = [(s, b, v) for s, b, v in pairs if b is not None and v is not None]
                if not pairs:
                    continue
                d = [v - b for _, b, v in pairs]
                mean, half, n = mean_ci(d)
                rec = {"variant": variant, "model": model, "multiple": m, "steps": var[pairs[0][0]]["steps"],
                       "metric": key, "title": title, "seeds": ",".join(str(s) for s, _, _ in pairs),
                       "real": float(np.mean([b for _, b, _ in pairs])),
                       "variant_mean": float(np.mean([v for _, _, v in pairs])),
                       "change_per_seed": d, "change": mean, "change_ci95": half, "n": n,
                       "verdict": verdict(mean, half)}
                if relative:
                    rel = [(v - b) / b for _, b, v in pairs]
                    rm, rh, _ = mean_ci(rel)
                    rec.update(relative_per_seed=rel, relative=rm, relative_ci95=rh)
                out.append(rec)
    return out


def _by_seed(rows: list[dict], variant: str, model: str, multiple: float) -> dict[int, dict]:
    return {r["seed"]: r for r in rows if r["model"] == model and variant_of(r) == variant
            and abs(r["multiple"] - multiple) < 1e-9}


def goals(summary: list[dict], pairs: list[dict]) -> list[str]:
    """The issue's goals, checked on what was measured: real+twin at least 40 % lower median
    translation than real only beyond its interval; twin only below the mean-position floor."""
    lines = []
    for p in pairs:
        if p["metric"] != "best_median_translation_m" or p["variant"] != "real+twin" or "relative" not in p:
            continue
        rm, rh = p["relative"], p["relative_ci95"]
        met = np.isfinite(rh) and rm <= -0.40 and rm + rh < 0
        ci = f"± {100 * rh:.0f}" if np.isfinite(rh) else "(one seed: no interval)"
        lines.append(f"- real+twin against real, {p['model']} at {p['multiple']:g}x: {100 * rm:+.0f} % "
                     f"{ci} (seeds {p['seeds']}): goal (at least 40 % lower, beyond the interval) "
                     f"**{'met' if met else 'not met'}**" + ("" if met else f" ({p['verdict']})") + _of(p) + ".")
    for r in summary:
        if r["variant"] != "twin" or not r.get("best_median_translation_m_n"):
            continue
        m, h, floor = r["best_median_translation_m"], r["best_median_translation_m_ci95"], r["floor_mean_position_m"]
        said = ("one seed: no interval to judge it by" if not np.isfinite(h) else
                "beats the floor, beyond its interval" if m + h < floor else
                "does not beat the floor beyond its interval")
        ci = f"± {h:.3f}" if np.isfinite(h) else "(one seed: no interval)"
        lines.append(f"- twin only, {r['model']} at {r['multiple']:g}x: {m:.3f} {ci} m against the floor "
                     f"{floor:.3f} m: **{said}**{_of(r)}.")
    return lines


def _of(r: dict) -> str:
    return f" (session {r['session']})" if r.get("session") is not None else ""


def _pm(m, h, f) -> str:
    if m is None or not np.isfinite(m):
        return "-"
    return f.format(m) + ("" if h is None or not np.isfinite(h) else f" ± {f.format(h)}")


def _budget(r: dict) -> str:
    before = r.get("steps_before") or 0
    return (f"{r['multiple']:g}x ({r['steps']}" + (f" = {before} twin + {r['steps'] - before} real)" if before else ")")
            + _recipe_mark(r, ", "))


def _recipe_mark(r: dict, sep: str) -> str:
    """sep + what a row's recipe changed from the demo's ('cosine' for a decaying rate, 'jitter S'
    for colour jitter), '' for the demo's own (rows without the fields predate the options)."""
    marks = [] if r.get("lr_schedule", "constant") == "constant" else [r["lr_schedule"]]
    if r.get("color_jitter"):
        marks.append(f"jitter {r['color_jitter']:g}")
    return sep + ", ".join(marks) if marks else ""


def _session(r: dict) -> str:
    """' | S |' for a row of a published table that merges sessions (`--publish`), else ''."""
    return f" {r['session']} |" if r.get("session") is not None else ""


def _share(meta: dict) -> str:
    """', real+twin share 15/32' for a run whose real+twin variant mixed views into every batch."""
    if "real+twin" not in (meta.get("variants") or []) or meta.get("extra_ratio") is None:
        return ""
    b = int(meta.get("batch_size") or 32)
    return f", real+twin share {round(meta['extra_ratio'] * b)}/{b}"


def _schedules(meta: dict) -> str:
    """Which learning-rate schedule each session's runs used (constant before the option existed)."""
    text = {"constant": "Adam at 1e-3 throughout", "cosine": "Adam from 1e-3 falling to 0 over each run (cosine)"}
    sessions = meta.get("sessions") or {"": meta}
    by = {}
    for k, m in sessions.items():
        by.setdefault(m.get("lr_schedule", "constant"), []).append(k)
    jit = {k: m["color_jitter"] for k, m in sessions.items() if m.get("color_jitter")}
    jitter = ("" if not jit else " Colour jitter on the training colour crops (brightness, contrast, saturation "
              "scaled by factors drawn from [1-S, 1+S]): " + "; ".join(
                  f"S = {v:g}" + (f" (session {k})" if k else "") for k, v in jit.items()) + ", none elsewhere.")
    if len(by) == 1:
        return f"Learning rate: {text[next(iter(by))]}." + jitter
    return "Learning rate: " + "; ".join(f"{text[k]} (session {', '.join(v)})" for k, v in by.items()) + "." + jitter


def results_md(summary: list[dict], meta: dict, pairs: list[dict] | None = None) -> str:
    variants = list(dict.fromkeys(r["variant"] for r in summary))
    sess = " session |" if any(r.get("session") is not None for r in summary) else ""
    dash = "---|" if sess else ""
    sessions = meta.get("sessions") or {}
    per_epoch = ("; ".join(f"session {k}: " + ", ".join(f"{v} {n}" for v, n in _per_epoch(m).items())
                           for k, m in sessions.items()) if sessions else
                 ", ".join(f"{k} {v}" for k, v in _per_epoch(meta).items()))
    lines = ["# A real recording: real only, with its twin's views, then ICP against its twin", "",
             f"Data: `{meta['data']}` (train: {meta['train_frames']} frames after the held-out validation "
             f"blocks; test: {meta['test_frames']} frames). Budget: multiples of the demo's {demo_steps()} "
             f"optimisation steps (batch {meta['batch_size']}; steps per epoch: {per_epoch}; a budget is "
             "whole epochs, so a variant may take a few steps more than the multiple, as its row says). "
             "Each cell: mean ± half-width of the 95 % interval (Student t) over the seeds (n in the last "
             "column; no interval with one seed). best.pt: selected on the held-out training frames "
             "(spread blocks of the real training split, for every variant) among the epochs of that budget; "
             "last.pt: the last epoch of that budget. " + _schedules(meta), ""]
    if set(variants) - {"real"}:
        views = "; ".join(f"session {k}: `{m.get('views')}` ({m.get('views_frames')} frames{_share(m)})"
                          for k, m in sessions.items() if m.get("views")) if sessions else \
            f"`{meta.get('views')}` ({meta.get('views_frames')} frames{_share(meta)})"
        lines += [f"Variants: {', '.join(variants)}. Views: {views}. "
                  "real+twin: that share of every batch are views, the rest real frames; twin: views only; "
                  "twin-then-real: the twin run's last.pt after the budget's twin steps, then real frames.", ""]
    if sessions:
        lines += [f"Sessions: {', '.join(sessions)} (the last column): each session's rows are summarised on "
                  "their own, never pooled with another's, and pairs are within a session (the docs page says "
                  "which twin, views and runs each session used).", ""]
    lines += [f"Floor (always answering the mean training position): median {meta['floor_m']:.3f} m.", ""]
    for ckpt in ("best", "last"):
        lines += [f"## {ckpt}.pt on the test split", "",
                  "| variant | model | budget (steps) | " + " | ".join(t for _, t, _ in METRICS) + " | seeds |" + sess,
                  "|---|---|---|" + "---|" * len(METRICS) + "---|" + dash]
        for r in summary:
            cells = [_pm(r[f"{ckpt}_{k}"], r[f"{ckpt}_{k}_ci95"], f) for k, _, f in METRICS]
            lines.append(f"| {r['variant']} | {r['model']} | {_budget(r)} | " + " | ".join(cells)
                         + f" | {r['seed_list']} |" + _session(r))
        lines.append("")
    icp = [r for r in summary if r.get("best_refined_within_5cm_5deg_n")]
    if icp:
        lines += ["## best.pt + ICP against the twin", "",
                  "| variant | model | budget (steps) | " + " | ".join(t for _, t, _ in ICP_METRICS) + " | seeds |"
                  + sess,
                  "|---|---|---|" + "---|" * len(ICP_METRICS) + "---|" + dash]
        for r in icp:
            seeds = r["best_refined_within_5cm_5deg_n"]
            cells = [_pm(r[f"best_{k}"], r[f"best_{k}_ci95"], f) for k, _, f in ICP_METRICS]
            lines.append(f"| {r['variant']} | {r['model']} | {_budget(r)} | " + " | ".join(cells)
                         + f" | {seeds} of {r['seed_list']} |" + _session(r))
        lines += ["", "The ground truth is a tracked estimate: below about a centimetre the precision "
                  "measures the labels as much as the method.", ""]
    if pairs:
        lines += ["## Each variant against real only, paired by seed", "",
                  "Change = variant minus real only, per seed, then mean ± 95 % interval over the seeds "
                  "(relative: the change over real only's value). A change whose interval holds 0 is "
                  "no difference. best.pt unless the metric says last.pt.", "",
                  "| variant | model | budget | metric | real only | variant | change | relative | verdict | seeds |"
                  + sess,
                  "|---|---|---|---|---|---|---|---|---|---|" + dash]
        fmt = {k: f for k, _, f, _ in PAIRED}
        for p in pairs:
            f = fmt[p["metric"]]
            plain = f.replace("+", "")
            rel = (f"{100 * p['relative']:+.0f} % ± {100 * p['relative_ci95']:.0f}"
                   if "relative" in p and np.isfinite(p["relative_ci95"]) else "-")
            ch = f.format(p["change"])
            if np.isfinite(p["change_ci95"]):
                ch += f" ± {plain.format(p['change_ci95'])}"
            lines.append(f"| {p['variant']} | {p['model']} | {p['multiple']:g}x | {p['title']} | "
                         f"{plain.format(p['real'])} | {plain.format(p['variant_mean'])} | {ch} | {rel} | "
                         f"{p['verdict']} | {p['seeds']} |" + _session(p))
        lines.append("")
        g = goals(summary, pairs)
        if g:
            lines += ["## The goals", ""] + g + [""]
    return "\n".join(lines)


def _per_epoch(meta: dict) -> dict:
    return meta.get("steps_per_epoch_by_variant") or {"real": meta["steps_per_epoch"]}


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
                ax.plot(x, [r[f"last_{key}"] for r in sel], ".-", color=colours[model], lw=1, alpha=0.8, ms=5,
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
    # one legend under both panels: inside a panel it covered the validation curves
    handles, labels = axes[0].get_legend_handles_labels()
    rows_of_legend = -(-len(labels) // 4)
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=4, frameon=False)
    fig.suptitle("Real only: test error (last.pt, best.pt) and validation error against optimisation steps")
    fig.tight_layout(rect=(0, 0.045 * rows_of_legend + 0.02, 1, 1))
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


VARIANT_COLOURS = {"real": "tab:blue", "real+twin": "tab:orange", "twin": "tab:green", "twin-then-real": "tab:red"}


def _whisker(mean: float, half: float, share: bool) -> list[list[float]]:
    """errorbar's (below, above) for mean +- half, cut at 0 (an error, a share) and at 1 (a share)."""
    return [[min(half, mean)], [min(half, 1.0 - mean) if share else half]]


def plot_results(summary: list[dict], rows: list[dict], path: Path) -> None:
    """best.pt per variant, model and budget: seeds as dots, mean and 95 % interval as bar and
    whiskers (one colour per variant); the floor dashed; the share within 5 cm / 5 deg after ICP
    where measured."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    icp = [r for r in summary if r.get("best_refined_within_5cm_5deg_n")]
    panels = [("best_median_translation_m", "best.pt median translation (m)", summary)]
    if icp:
        panels.append(("best_refined_within_5cm_5deg", "share within 5 cm / 5 deg after ICP", icp))
    # one panel per row, as wide as its bars need: side by side, a few sessions made the figure too wide to read
    width = max(7.5, 0.75 * max(len(recs) for _, _, recs in panels) + 1.8)
    fig, axes = plt.subplots(len(panels), 1, figsize=(width, 4.4 * len(panels) + 0.5), squeeze=False)
    for ax, (key, title, recs) in zip(axes[:, 0], panels):
        labels = [f"{r['model'].replace('_', ' ')}\n{r['variant']}\n{r['multiple']:g}x ({int(r['steps'])})"
                  + _recipe_mark(r, "\n")  # its own line: the budget line is as wide as a bar
                  + (f"\ns{r['session']}, " if r.get("session") is not None else "\n") + f"n {r[f'{key}_n']}"
                  for r in recs]
        for i, r in enumerate(recs):
            colour = VARIANT_COLOURS.get(r["variant"], "tab:grey")
            ax.bar(i, r[key], width=0.6, color=colour, alpha=0.35)
            if np.isfinite(r[f"{key}_ci95"]):
                ax.errorbar(i, r[key], yerr=_whisker(r[key], r[f"{key}_ci95"], key != "best_median_translation_m"),
                            color="k", capsize=4, ls="none")
            v = [x[key] for x in rows if x["model"] == r["model"] and variant_of(x) == r["variant"]
                 and abs(x["multiple"] - r["multiple"]) < 1e-9 and x.get(key) is not None
                 and x.get("session") == r.get("session")]
            ax.plot(np.full(len(v), i), v, "o", color=colour, ms=4)
        handles = [Patch(color=VARIANT_COLOURS.get(v, "tab:grey"), alpha=0.5, label=v)
                   for v in dict.fromkeys(r["variant"] for r in recs)]
        if key == "best_median_translation_m":
            floor = float(np.median([r["floor_mean_position_m"] for r in rows]))
            handles.append(ax.axhline(floor, color="k", ls="--", lw=1, label=f"mean position ({floor:.2f} m)"))
            top = max([floor] + [x[key] for x in rows if x.get(key) is not None]
                      + [r[key] + r[f"{key}_ci95"] for r in recs if np.isfinite(r[f"{key}_ci95"])])
            ax.set_ylim(0, 1.3 * top)  # headroom: the legend sits above the bars
        else:  # a share: whiskers end at 1; headroom for the legend
            ax.set_ylim(0, 1.2)
        ax.legend(handles=handles, fontsize=7, loc="upper right", ncol=2)
        ax.set_xlim(-0.7, len(recs) - 0.3)
        ax.set_xticks(range(len(recs)), labels, fontsize=7)
        ax.set_ylabel(title)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"best.pt (selected on held-out training frames) on the test split of --data, "
                 f"{rows[-1]['test_frames']} frames (no real frame outside --data read)\n"
                 "bar: mean over seeds, whiskers: 95 % interval (Student t; a share's cut at 0 and 1), "
                 "dots: one seed each, n: seeds; budget: multiple of the demo's steps (optimisation steps); "
                 "s: session", fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def collect_rows(out: Path) -> list[dict]:
    """Every finished stop under OUT/runs (of this process and of others sharing OUT), in order."""
    rows = [json.loads(f.read_text()) for f in sorted((out / "runs").glob("**/steps-*/row.json"))]
    order = {v: i for i, v in enumerate(rv.VARIANTS)}
    return sorted(rows, key=lambda r: (order.get(variant_of(r), 99), r["model"], r["seed"], r["steps"]))


def write_outputs(out: Path, budgets: list[float], meta: dict) -> None:
    rows = collect_rows(out)
    if not rows:
        return
    meta = _with_test(meta, rows)
    atomic_write_json(out / "curve.json", {"meta": meta, "rows": rows})
    _write_csv(out / "curve.csv", rows)
    summary = summarise(rows, budgets)
    if summary:
        pairs = paired(rows, budgets)
        atomic_write_json(out / "results.json", {"meta": meta, "summary": summary, "paired": pairs})
        _write_csv(out / "results.csv", summary)
        if pairs:
            _write_paired_csv(out / "paired.csv", pairs)
        atomic_write_text(out / "results.md", results_md(summary, meta, pairs))
        plot_results(summary, rows, out / "results.png")
    real = [r for r in rows if variant_of(r) == "real"]
    if real:
        plot_curve(real, out / "curve.png")


def _write_csv(path: Path, rows: list[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def _with_test(meta: dict, rows: list[dict]) -> dict:
    """meta with the test split's size and the mean-position floor, as the rows measured them."""
    return {**meta, "test_frames": rows[-1]["test_frames"], "floor_m": rows[-1]["floor_mean_position_m"]}


def _write_paired_csv(path: Path, pairs: list[dict]) -> None:
    """paired.csv: one row per pair, its per-seed lists joined by ';'."""
    _write_csv(path, [{k: (";".join(f"{x:.6g}" for x in v) if isinstance(v, list) else v) for k, v in p.items()}
                      for p in pairs])


def _read_csv(path: Path) -> list[dict]:
    """Rows of a table written by _write_csv, numbers as numbers ('' -> None)."""
    def num(v: str):
        if v == "":
            return None
        for kind in (int, float):
            try:
                return kind(v)
            except ValueError:
                pass
        return v
    with open(path, newline="") as f:
        return [{k: num(v) for k, v in r.items()} for r in csv.DictReader(f)]


def session_key(label: str) -> tuple:
    """Sessions in the order they ran: by the number a label starts with, then the rest ("9" < "9b" < "10")."""
    digits = len(label) - len(label.lstrip("0123456789"))
    return (int(label[:digits]) if digits else math.inf, label[digits:])


def publish(out: Path, dest: Path, budgets: list[float], meta: dict, session: str,
            untagged: str | None = None) -> None:
    """Merge OUT's rows (tagged `session`) into the tables published in DEST (results.{md,csv,json,
    png}, paired.csv, curve.csv), whose run folders may be gone: DEST's rows of `session` are
    replaced, the others kept; DEST's rows without a session are those of `untagged` (refused
    when it is not given). Summaries and pairs are made per session, never across sessions."""
    rows = collect_rows(out)
    if not rows:
        raise FusionlocError(f"--publish: no finished stop under {out / 'runs'}")
    meta = _with_test(meta, rows)
    new = {"rows": rows, "summary": summarise(rows, budgets), "paired": paired(rows, budgets)}
    old = {"rows": [], "summary": [], "paired": []}
    sessions = {}
    if (dest / "results.json").is_file():
        res = json.loads((dest / "results.json").read_text())
        old.update(summary=res["summary"], paired=res.get("paired", []))
        old["rows"] = _read_csv(dest / "curve.csv") if (dest / "curve.csv").is_file() else []
        sessions = res["meta"].get("sessions") or ({untagged: res["meta"]} if untagged is not None else {})
    for part, recs in old.items():
        for r in recs:
            if r.get("session") is None:
                if untagged is None:
                    raise FusionlocError(f"--publish {dest}: its {part} rows carry no session; give "
                                         "--published-session LABEL (the session that published them)")
                r["session"] = untagged
            r["session"] = str(r["session"])
    order = {v: i for i, v in enumerate(rv.VARIANTS)}
    merged = {}
    for part in ("rows", "summary", "paired"):
        recs = [r for r in old[part] if r["session"] != session] + [{**r, "session": session} for r in new[part]]
        merged[part] = sorted(recs, key=lambda r: (order.get(variant_of(r), 99), r["model"], r["multiple"],
                                                   session_key(r["session"]), r.get("seed", 0), r.get("steps", 0)))
    sessions = {**{k: v for k, v in sessions.items() if k != session}, session: meta}
    meta = {**meta, "sessions": dict(sorted(sessions.items(), key=lambda kv: session_key(kv[0])))}
    dest.mkdir(parents=True, exist_ok=True)
    atomic_write_json(dest / "results.json", {"meta": meta, "summary": merged["summary"], "paired": merged["paired"]})
    _write_csv(dest / "results.csv", merged["summary"])
    _write_csv(dest / "curve.csv", merged["rows"])
    if merged["paired"]:
        _write_paired_csv(dest / "paired.csv", merged["paired"])
    atomic_write_text(dest / "results.md", results_md(merged["summary"], meta, merged["paired"]))
    plot_results(merged["summary"], merged["rows"], dest / "results.png")


@dataclass
class Plan:
    """Everything the jobs share: data, arms, ladders, the twin and the command's options."""

    data: Path
    out: Path
    arms: dict
    budgets: list[float]
    curve: list[float]
    curve_seeds: set
    icp_budgets: list[float]
    twin: Path | None
    args: argparse.Namespace
    meta: dict

    def icp(self, multiple: float) -> bool:
        return any(abs(multiple - b) < 1e-9 for b in self.icp_budgets)

    def ladder(self, variant: str, model: str, seed: int) -> list[float]:
        """The budgets one (variant, model, seed) run stops at (twin-then-real: one run per budget)."""
        ladder = set(self.budgets)
        if variant == "real" and model == self.args.curve_model and seed in self.curve_seeds:
            ladder |= set(self.curve)
        if variant == "twin" and "twin-then-real" in self.arms:  # the twin phases of twin-then-real
            ladder |= {self.args.twin_phase * b for b in self.budgets if self.args.twin_phase > 0}
        return sorted(ladder)


def _stop(plan: Plan, variant: str, model: str, seed: int, multiple: float, epochs: int, **kw) -> dict:
    arm = plan.arms[variant]
    run = kw.pop("run", None) or run_dir(plan.out, variant, model, seed)
    check_recipe(run, plan.args)
    row = run_stop(plan.data, model, seed, run, multiple, epochs, arm.per_epoch, plan.icp(multiple), plan.twin,
                   plan.args, arm=arm, **kw)
    want = round(multiple * demo_steps())
    if row["steps"] != want and not row.get("cached"):
        log.warning("%s %s seed %d: %d steps at %gx, not %d (whole epochs of %d steps)", variant, model, seed,
                    row["steps"], multiple, want, arm.per_epoch)
    return row


def check_one_stop(plan: Plan, jobs: list[tuple[str, str, int]]) -> None:
    """A decaying schedule ends at its run's last epoch: every run of `jobs` (and the twin phase of
    twin-then-real) must have a single stop."""
    runs = set(jobs) | {("twin", m, s) for v, m, s in jobs if v == "twin-then-real"}
    for variant, model, seed in sorted(runs):
        ladder = plan.budgets if variant == "twin-then-real" else plan.ladder(variant, model, seed)
        if len(ladder) > 1:
            raise SystemExit(f"--lr-schedule {plan.args.lr_schedule}: one budget per run (the rate reaches 0 at "
                             f"the run's end), but {variant} {model} seed {seed} would stop at "
                             f"{', '.join(f'{b:g}x' for b in ladder)}; give --budgets and --curve one and the "
                             "same budget")


def run_job(plan: Plan, variant: str, model: str, seed: int, upto: float = math.inf) -> list[dict]:
    """Every stop of one (variant, model, seed) up to the budget `upto` (finished ones are read)."""
    rows = []
    if variant != "twin-then-real":
        for multiple, epochs in stops(plan.ladder(variant, model, seed), plan.arms[variant].per_epoch):
            if multiple <= upto + 1e-9:
                rows.append(_stop(plan, variant, model, seed, multiple, epochs))
        return rows
    phase = plan.args.twin_phase
    for b in plan.budgets:
        if b > upto + 1e-9:
            continue
        init, before = None, 0
        if phase > 0:
            first = _stop(plan, "twin", model, seed, phase * b,
                          rv.epochs_for(phase * b * demo_steps(), plan.arms["twin"].per_epoch))
            init, before = Path(first["run"]) / "last.pt", first["steps"]
        epochs = rv.epochs_for(b * demo_steps() - before, plan.arms[variant].per_epoch)
        run = run_dir(plan.out, variant, model, seed) / f"twin-{before:05d}"
        rows.append(_stop(plan, variant, model, seed, b, epochs, run=run, init=init, steps_before=before))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", required=True, help="a recording in the 7-Scenes layout")
    p.add_argument("--out", required=True, help="run folder (resumable)")
    p.add_argument("--models", default="pointnet_pose,fusionloc,depth_posenet")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--variants", default="real",
                   help=f"comma-separated, of {','.join(rv.VARIANTS)} (all but real need --views)")
    p.add_argument("--views", default=None,
                   help="the twin's views in the 7-Scenes layout (simloc render --scene TWIN.ply --poses free-space)")
    p.add_argument("--extra-ratio", type=float, default=15 / 32,
                   help="real+twin: the views' share of every batch (15/32: 17 real frames and 15 views)")
    p.add_argument("--twin-phase", type=float, default=0.5,
                   help="twin-then-real: the share of each budget's steps trained on the views first")
    p.add_argument("--curve-model", default="pointnet_pose",
                   help="the model whose real-only runs stop at every --curve budget")
    p.add_argument("--curve", default="0.25,0.5,1,2,3,5,7,10",
                   help="learning-curve stops, multiples of the demo's optimisation steps")
    p.add_argument("--curve-seeds", default=None,
                   help="the seeds whose runs stop at the --curve budgets (default: all)")
    p.add_argument("--budgets", default="1,3", help="stops of every model (multiples of the demo's steps)")
    p.add_argument("--icp-budgets", default="1,3", help="stops whose best.pt is also refined by ICP ('' for none)")
    p.add_argument("--twin", default=None, help="twin mesh (default: fused from the training frames)")
    p.add_argument("--max-train-frames", type=int, default=None)
    p.add_argument("--order", choices=["seed", "model", "budget"], default="seed",
                   help="seed: every model at seed 0, then seed 1, ...; model: all seeds of one model first; "
                        "budget: every run to the smallest budget first, then to the next")
    p.add_argument("--collect", action="store_true",
                   help="only rebuild the tables and figures from the finished stops under --out")
    p.add_argument("--publish", default=None, metavar="DIR",
                   help="with --collect: merge OUT's rows, as session --session, into the tables published in "
                        "DIR (e.g. docs/real), keeping DIR's rows of other sessions")
    p.add_argument("--session", default=None, help="--publish: the label of OUT's rows")
    p.add_argument("--published-session", default=None,
                   help="--publish: the session of DIR's rows that carry none (tables published before sessions)")
    p.add_argument("--lr-schedule", choices=["constant", "cosine"], default="constant",
                   help="cosine: the rate falls from 1e-3 to 0 over each run; one budget a run (--budgets and "
                        "--curve name the same single one), one schedule per --out")
    p.add_argument("--color-jitter", type=numeric(float, 0, 1), default=0.0, metavar="S",
                   help="training colour crops' brightness, contrast and saturation scaled by factors drawn from "
                        "[1-S, 1+S] (fusionloc train --color-jitter); 0: off, the demo's recipe; one per --out")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--no-figures", action="store_true",
                   help="each stop's evaluations write no figures (the run's results.png and curve.png are written)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        return _main(args)
    except FusionlocError as e:
        print(f"real_recording: {e}", file=sys.stderr)
        return 2


def _main(args) -> int:
    data, out = Path(args.data), Path(args.out).resolve()
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    check_models(models)
    variants = rv.parse_variants(args.variants)
    try:
        seeds = sorted({int(s) for s in args.seeds.split(",") if s.strip()})
        curve_seeds = set(seeds) if args.curve_seeds is None else {int(s) for s in args.curve_seeds.split(",")
                                                                   if s.strip()}
    except ValueError:
        raise SystemExit(f"--seeds {args.seeds!r} / --curve-seeds {args.curve_seeds!r}: "
                         "expected comma-separated integers") from None
    curve, budgets = floats(args.curve, "--curve"), floats(args.budgets, "--budgets")
    icp_budgets = floats(args.icp_budgets, "--icp-budgets") if args.icp_budgets.strip() else []
    if args.publish and not (args.collect and args.session):
        raise SystemExit("--publish DIR: needs --collect and --session LABEL")
    if not 0 <= args.twin_phase < 1:
        raise SystemExit(f"--twin-phase {args.twin_phase}: expected a share of the budget in [0, 1)")
    SevenScenesReader(data, "test")  # the test split reads, before anything runs
    out.mkdir(parents=True, exist_ok=True)
    arms, info = make_arms(args, data, out, variants)
    import torch
    torch.set_num_threads(args.threads)
    twin = make_twin(data, out) if args.twin is None and icp_budgets else (Path(args.twin) if args.twin else None)
    meta = {"data": str(data), "batch_size": 32, "demo_steps": demo_steps(), "threads": args.threads,
            "variants": variants, "lr_schedule": args.lr_schedule, "color_jitter": args.color_jitter, **info}
    plan = Plan(data, out, arms, budgets, curve, curve_seeds, icp_budgets, twin, args, meta)
    jobs = [(v, m, s) for s in seeds for v in variants for m in models] if args.order != "model" else \
        [(v, m, s) for v in variants for m in models for s in seeds]
    if args.lr_schedule != "constant":
        check_one_stop(plan, jobs)
    if args.collect:
        write_outputs(out, budgets, meta)
        if args.publish:
            publish(out, Path(args.publish), budgets, meta, args.session, args.published_session)
        jobs = []
    levels = sorted({b for v, m, s in jobs for b in plan.ladder(v, m, s)}) if args.order == "budget" else [math.inf]
    for upto in levels:
        for variant, model, seed in jobs:
            for row in run_job(plan, variant, model, seed, upto):
                if row.get("cached"):  # finished before: nothing new to write
                    continue
                write_outputs(out, budgets, meta)
                log.info("%s %s seed %d, %d steps: last.pt %.3f m, best.pt %.3f m (floor %.3f m)", variant, model,
                         seed, row["steps"], row["last_median_translation_m"], row["best_median_translation_m"],
                         row["floor_mean_position_m"])
    print((out / "results.md").read_text() if (out / "results.md").is_file() else "no budget row yet")
    return 0


if __name__ == "__main__":
    sys.exit(main())
