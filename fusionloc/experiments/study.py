"""`fusionloc study`: how depth quality changes localisation accuracy.

For each depth condition the dataset is made once from the source dataset's ideal depth
(`simloc degrade`, or `simloc render --sensor stereo` with the source's own settings, so
poses and colour are the same), then every model is trained on the same budget and seed(s)
and evaluated on the test split: one row per (model, condition, seed) in results.csv,
a table in results.md, a plot in results.png. Finished cells are kept when a killed study
is run again.

Conditions: `NAME[@NOISE_SCALE][:EFFECT=off[,EFFECT=off...]][:near]`, e.g. `ideal`,
`kinect_v1@2`, `kinect_v1@1:shadows=off`, `blur11`, `stereo`.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import logging
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusionloc.data.checks import check_output_dir
from fusionloc.errors import FusionlocError
from fusionloc.experiments.runs import check_models, train_and_evaluate
from fusionloc.training.train import TrainConfig
from simloc.format import (
    atomic_write_json,
    atomic_write_text,
    list_sequence_frames,
    read_depth_png,
    sequence_dir_name,
    split_sequences,
)

log = logging.getLogger("fusionloc.experiments.study")

METRIC_KEYS = ["median_translation_m", "median_rotation_deg", "mean_translation_m", "mean_rotation_deg",
               "within_5cm_5deg", "within_10cm_10deg", "within_25cm_25deg"]
RESULT_COLUMNS = ["model", "depth", "seed", *METRIC_KEYS, "valid_depth", "mean_position_baseline_m", "frames_test",
                  "run"]


class StudyError(FusionlocError, ValueError):
    pass


@dataclass
class DepthCondition:
    label: str
    sensor: str
    noise_scale: float | None = None
    off: list = field(default_factory=list)
    near_mode: bool = False

    @property
    def slug(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.@=-]+", "_", self.label.replace(":", "_").replace(",", "_"))


def parse_condition(text: str) -> DepthCondition:
    """'kinect_v1@2:shadows=off,grazing=off' -> DepthCondition (grammar: simloc.sensors.spec)."""
    from simloc.sensors import sensor_names
    from simloc.sensors.spec import parse_sensor_spec

    text = text.strip()
    try:
        name, params = parse_sensor_spec(text)
    except ValueError as e:
        raise StudyError(f"depth condition: {e}") from None
    if name not in sensor_names():
        raise StudyError(f"depth condition {text!r}: unknown sensor {name!r}; known: {', '.join(sensor_names())}")
    cond = DepthCondition(label=text, sensor=name, noise_scale=params.get("noise_scale"),
                          off=list(params.get("off", [])), near_mode=bool(params.get("near_mode")))
    if cond.noise_scale is not None and cond.noise_scale < 0:
        raise StudyError(f"depth condition {text!r}: noise scale must be >= 0")
    if name == "stereo" and (cond.noise_scale is not None or cond.off or cond.near_mode):
        raise StudyError(f"depth condition {text!r}: stereo takes no noise scale or effect switches")
    if name == "external":  # its dir=/fn= source cannot be given in a condition: fail before degrading
        raise StudyError(f"depth condition {text!r}: the external sensor needs --sensor-param dir=... or "
                         "fn=..., which a study condition cannot pass; make that dataset with `simloc degrade "
                         "--sensor external --sensor-param dir=PRED` and train on it")
    return cond


def _run(cmd: list[str]) -> None:
    log.info("running %s", " ".join(cmd))
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise StudyError(f"`{' '.join(cmd)}` failed: {p.stderr.strip().splitlines()[-1] if p.stderr else p.returncode}")


def make_condition_dataset(src: Path, cond: DepthCondition, out: Path, workers: int = 2) -> Path:
    """The source dataset under a depth condition, made once (a finished one is reused)."""
    manifest = out / "manifest.json"
    if manifest.is_file() and json.loads(manifest.read_text()).get("complete"):
        return out
    simloc = [sys.executable, "-m", "simloc"]
    if cond.sensor == "stereo":  # a second camera must be rendered
        m = json.loads((src / "manifest.json").read_text())
        fps = m["frames_per_sequence"]
        scene = m.get("scene_source") if Path(str(m.get("scene_source", ""))).is_file() else m["scene"]
        cmd = simloc + ["render", "--scene", str(scene), "--frames", str(sum(fps.values())),
                        "--sequences", str(len(m["sequences"])), "--test-sequences", str(len(m["test_sequences"])),
                        "--width", str(m["width"]), "--height", str(m["height"]),
                        "--focal", str(m["camera"]["depth"]["fx"]), "--seed", str(m["seed"]),
                        "--rig", m.get("rig", "registered"), "--sensor", "stereo", "--out", str(out),
                        "--workers", str(workers), "--no-progress"]
        if out.exists():
            cmd.append("--resume")
    else:
        cmd = simloc + ["degrade", "--in", str(src), "--out", str(out), "--sensor", cond.sensor,
                        "--workers", str(workers)]
        if cond.noise_scale is not None:
            cmd += ["--noise-scale", str(cond.noise_scale)]
        if cond.off:
            cmd += ["--off", *cond.off]
        if cond.near_mode:
            cmd.append("--near-mode")
    _run(cmd)
    return out


def valid_depth_fraction(root: Path, split: str = "test", samples: int = 30) -> float:
    frames = [ref.depth_path for s in split_sequences(root, split)
              for ref in list_sequence_frames(root / sequence_dir_name(s), s)]
    pick = np.linspace(0, len(frames) - 1, min(samples, len(frames))).round().astype(int)
    return float(np.mean([(read_depth_png(frames[i]) > 0).mean() for i in pick]))


def run_study(data: str | Path, models: list[str], conditions: list[str], base: TrainConfig, seeds: int = 1,
              out: str | Path = "runs/study", workers_degrade: int = 2) -> Path:
    """Run (or continue) a study; returns the path of results.csv."""
    src = Path(data)
    if not (src / "manifest.json").is_file():
        raise StudyError(f"{src}: not a simloc dataset (no manifest.json); a study degrades its ideal depth")
    if seeds < 1:
        raise StudyError(f"--seeds must be at least 1, got {seeds}")
    check_models(models)
    if not conditions:
        raise StudyError("--depth: no depth condition given")
    conds = [parse_condition(c) for c in conditions]
    if len({c.slug for c in conds}) != len(conds):
        raise StudyError("depth conditions repeat")
    check_output_dir(out)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "study.json", {"data": str(src.resolve()), "models": models, "depth": conditions,
                                           "seeds": seeds, "train": base.to_dict()})
    rows = []
    for cond in conds:
        ds = make_condition_dataset(src, cond, out / "datasets" / cond.slug, workers_degrade)
        valid = valid_depth_fraction(ds)
        for model in models:
            for seed in range(seeds):
                run = out / "runs" / cond.slug / model / f"seed{seed}"
                cfg = copy.deepcopy(base)
                cfg.seed = base.seed + seed
                metrics = train_and_evaluate(ds, model, cfg, run)
                rows.append({"model": model, "depth": cond.label, "seed": cfg.seed,
                             **{k: metrics[k] for k in METRIC_KEYS}, "valid_depth": valid,
                             "mean_position_baseline_m": metrics.get("baseline_mean_position_median_translation_m"),
                             "frames_test": metrics.get("frames"), "run": str(run.relative_to(out))})
                write_results(rows, out, conditions, models)
    return out / "results.csv"


def write_results(rows: list[dict], out: Path, conditions: list[str], models: list[str]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=RESULT_COLUMNS, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "results.csv", buf.getvalue())
    atomic_write_text(out / "results.md", results_table(rows, conditions, models))
    plot_results(rows, conditions, models, out / "results.png")


def _agg(rows, model, cond, key):
    v = np.array([r[key] for r in rows if r["model"] == model and r["depth"] == cond], float)
    return (float(v.mean()), float(v.std()), len(v)) if len(v) else (np.nan, np.nan, 0)


def results_table(rows: list[dict], conditions: list[str], models: list[str]) -> str:
    lines = ["| depth | valid depth | " + " | ".join(models) + " |", "|---|---|" + "---|" * len(models)]
    for c in conditions:
        valid = next((r["valid_depth"] for r in rows if r["depth"] == c), np.nan)
        cells = []
        for m in models:
            t, ts, n = _agg(rows, m, c, "median_translation_m")
            r, rs, _ = _agg(rows, m, c, "median_rotation_deg")
            if n == 0:
                cells.append("-")
            elif n == 1:
                cells.append(f"{t:.2f} m, {r:.1f}°")
            else:
                cells.append(f"{t:.2f} ± {ts:.2f} m, {r:.1f} ± {rs:.1f}° (n={n})")
        shown = "-" if not np.isfinite(valid) else f"{100 * valid:.0f} %"
        lines.append(f"| {c} | {shown} | " + " | ".join(cells) + " |")
    base = next((r["mean_position_baseline_m"] for r in rows), None)
    if base is not None:
        lines.append("")
        lines.append(f"Median test translation error of always predicting the mean training position: {base:.2f} m.")
    return "\n".join(lines) + "\n"


def plot_results(rows: list[dict], conditions: list[str], models: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    x = np.arange(len(conditions))
    for m in models:
        for k, key, unit in ((0, "median_translation_m", "m"), (1, "median_rotation_deg", "deg")):
            stats = [_agg(rows, m, c, key) for c in conditions]
            mean = np.array([s[0] for s in stats])
            std = np.array([s[1] for s in stats])
            ax[k].errorbar(x, mean, yerr=std, marker="o", capsize=3, label=m)
            ax[k].set_ylabel(f"median {key.split('_')[1]} error ({unit})")
    base = next((r["mean_position_baseline_m"] for r in rows), None)
    if base is not None:
        ax[0].axhline(base, color="0.5", ls="--", lw=1, label="mean-position baseline")
    for a in ax:
        a.set_xticks(x, conditions, rotation=30, ha="right")
        a.grid(alpha=0.3)
        a.set_xlabel("depth condition")
    ax[0].legend()
    fig.suptitle("localisation error against depth quality")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


DEFAULT_DEPTH = "ideal,kinect_v1@0.5,kinect_v1@1,kinect_v1@2,kinect_v1@4,blur11,stereo"


def split_conditions(text: str) -> list[str]:
    """'ideal,kinect_v1@1:shadows=off,grazing=off,near,blur11' -> conditions. Commas also separate
    a condition's effect list, so a token starts a new condition only when it begins with a sensor
    name; anything else ('grazing=off', 'near') continues the previous one."""
    import re

    from simloc.sensors import sensor_names

    names = set(sensor_names())
    out: list[str] = []
    for tok in (t.strip() for t in text.split(",")):
        if not tok:
            continue
        if out and re.split(r"[@:]", tok, maxsplit=1)[0] not in names:
            out[-1] += "," + tok
        else:
            out.append(tok)
    return out
