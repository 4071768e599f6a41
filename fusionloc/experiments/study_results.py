"""The tables and the plot of a depth-quality study, from its finished cells: mean and a 95 %
confidence interval (Student t over seeds) per (model, depth, labels) cell, and the difference
to a reference depth condition paired by seed, with its interval.

Used by `fusionloc study` after its cells and by `fusionloc study --collect OUT` (for cells run
as separate shards, e.g. a Slurm job array).
"""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path

import numpy as np
from scipy import stats

from fusionloc.evaluation.report import TEST_MARK, table_notes
from simloc.format import atomic_write_json, atomic_write_text

METRIC_KEYS = ["median_translation_m", "median_rotation_deg", "mean_translation_m", "mean_rotation_deg",
               "within_5cm_5deg", "within_10cm_10deg", "within_25cm_25deg"]
REFINED_KEYS = ["refined_median_translation_m", "refined_median_rotation_deg", "refined_within_5cm_5deg",
                "refined_success_median_translation_m", "refined_success_median_rotation_deg", "refine_converged"]
RESULT_COLUMNS = ["model", "depth", "labels", "seed", *METRIC_KEYS, *REFINED_KEYS, "valid_depth", "twin_no_surface",
                  "mean_position_baseline_m", "frames_test", "val_split", "model_selection_on_test", "run"]
TABLE_METRICS = [("median_translation_m", "median translation error (m)", "{:.3f}"),
                 ("median_rotation_deg", "median rotation error (deg)", "{:.2f}"),
                 ("refined_median_translation_m", "after ICP: median translation error (m)", "{:.4f}"),
                 ("refined_median_rotation_deg", "after ICP: median rotation error (deg)", "{:.3f}"),
                 ("refined_within_5cm_5deg", "after ICP: share of frames within 5 cm and 5 deg", "{:.2f}"),
                 ("refined_success_median_translation_m",
                  "after ICP, the frames within 5 cm and 5 deg: median translation error (m)", "{:.4f}"),
                 ("refined_success_median_rotation_deg",
                  "after ICP, the frames within 5 cm and 5 deg: median rotation error (deg)", "{:.3f}"),
                 ("refine_converged", "after ICP: share of frames converged", "{:.2f}")]


def mean_ci(values) -> tuple[float, float, int]:
    """(mean, half-width of the 95 % Student-t interval, n) of finite values; half-width nan for n < 2."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    n = len(v)
    if n == 0:
        return float("nan"), float("nan"), 0
    if n == 1:
        return float(v[0]), float("nan"), 1
    half = float(stats.t.ppf(0.975, n - 1) * v.std(ddof=1) / np.sqrt(n))
    return float(v.mean()), half, n


def _num(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def cell_values(rows, model, depth, labels, key) -> dict[int, float]:
    """{seed: value} of one cell."""
    return {int(r["seed"]): _num(r.get(key)) for r in rows
            if r["model"] == model and r["depth"] == depth and r.get("labels", "exact") == labels}


def paired_difference(rows, model, depth, reference, labels, key) -> tuple[float, float, int]:
    """Mean and 95 % CI half-width of metric(depth) - metric(reference) over the seeds both have."""
    a = cell_values(rows, model, depth, labels, key)
    b = cell_values(rows, model, reference, labels, key)
    seeds = sorted(set(a) & set(b))
    return mean_ci([a[s] - b[s] for s in seeds])


def _fmt(mean, half, n, f):
    if n == 0 or not np.isfinite(mean):
        return "-"
    if n == 1 or not np.isfinite(half):
        return f.format(mean) + " (n=1)"
    return f"{f.format(mean)} ± {f.replace('+', '').format(half)} (n={n})"


def _pct(v: float) -> str:
    return "-" if not np.isfinite(v) else f"{100 * v:.0f} %"


def _difference_cell(d, h, n, f) -> str:
    """A paired difference as 'd ± h (n=N)', bold where its interval excludes 0."""
    text = _fmt(d, h, n, f)
    return f"**{text}**" if n > 1 and np.isfinite(h) and abs(d) > h else text


def results_table(rows: list[dict], conditions: list[str], models: list[str], labels: list[str],
                  reference: str | None) -> str:
    """results.md: per metric a table of mean ± 95 % CI, then the paired difference to the reference."""
    out = ["# Depth-quality study", "",
           "Each cell: mean ± half-width of the 95 % confidence interval (Student t) over training seeds. "
           "Difference tables: the metric minus the reference condition's, paired by seed; **bold** where "
           "the interval excludes 0.", ""]
    chosen = sorted({str(r.get("validation") or r.get("val_split") or "unknown") for r in rows})
    if chosen:
        out += ["best.pt (the checkpoint evaluated) was selected on: " + "; ".join(chosen) + ".", ""]
    valid = {r["depth"]: _num(r.get("valid_depth")) for r in rows}
    holes = {r["depth"]: _num(r.get("twin_no_surface")) for r in rows}
    twin_col = any(np.isfinite(v) for v in holes.values())  # a study on a recording with twin:... conditions
    if twin_col:
        out += ["`valid depth`: share of test pixels with depth; `twin: no surface`: share of test pixels where "
                "the twin has no surface (depth 0 in every twin:... condition).", ""]
    have = {k for r in rows for k, v in r.items() if v not in (None, "") and np.isfinite(_num(v))}
    for key, title, f in TABLE_METRICS:
        if key not in have:
            continue
        for lab in labels:
            out += [f"## {title}, labels {lab}", "",
                    "| depth | valid depth | " + ("twin: no surface | " if twin_col else "") + " | ".join(models)
                    + " |", "|---|---|" + ("---|" if twin_col else "") + "---|" * len(models)]
            for c in conditions:
                cells = [_fmt(*mean_ci(cell_values(rows, m, c, lab, key).values()), f)
                         + (f" {TEST_MARK}" if _on_test(rows, m, c, lab) else "") for m in models]
                hole = f"{_pct(holes.get(c, float('nan')))} | " if twin_col else ""
                out.append(f"| {c} | {_pct(valid.get(c, float('nan')))} | {hole}" + " | ".join(cells) + " |")
            out.append("")
            if reference and reference in conditions and len(conditions) > 1:
                out += [f"Difference to `{reference}` (paired by seed):", "",
                        "| depth | " + " | ".join(models) + " |", "|---|" + "---|" * len(models)]
                for c in conditions:
                    if c == reference:
                        continue
                    cells = [_difference_cell(*paired_difference(rows, m, c, reference, lab, key), "{:+" + f[2:])
                             for m in models]
                    out.append(f"| {c} | " + " | ".join(cells) + " |")
                out.append("")
    out += _drift_table(rows, conditions, models, labels)
    base = next((_num(r.get("mean_position_baseline_m")) for r in rows), float("nan"))
    if np.isfinite(base):
        out.append(f"Median test translation error of always predicting the mean training position: {base:.2f} m.")
    notes = table_notes(rows)
    if notes:
        out += ["", notes.rstrip()]
    return "\n".join(out) + "\n"


DRIFT_METRICS = [("median_translation_m", "median translation error (m)", "{:+.3f}"),
                 ("refined_within_5cm_5deg", "after ICP: share of frames within 5 cm and 5 deg", "{:+.2f}"),
                 ("refined_success_median_translation_m",
                  "after ICP, the frames within 5 cm and 5 deg: median translation error (m)", "{:+.4f}")]


def _drift_table(rows, conditions, models, labels) -> list[str]:
    """What label drift costs: per metric, the drifted labels' value minus the exact labels',
    paired by seed."""
    if len(labels) < 2 or "exact" not in labels:
        return []
    have = {k for r in rows for k, v in r.items() if np.isfinite(_num(v))}
    out = []
    for key, title, f in DRIFT_METRICS:
        if key not in have:
            continue
        out += [f"## label drift: {title}, minus the exact labels' (paired by seed)", "",
                "| depth | labels | " + " | ".join(models) + " |", "|---|---|" + "---|" * len(models)]
        for c in conditions:
            for lab in (lab for lab in labels if lab != "exact"):
                cells = []
                for m in models:
                    a = cell_values(rows, m, c, lab, key)
                    b = cell_values(rows, m, c, "exact", key)
                    cells.append(_difference_cell(*mean_ci([a[s] - b[s] for s in sorted(set(a) & set(b))]), f))
                out.append(f"| {c} | {lab} | " + " | ".join(cells) + " |")
        out.append("")
    return out


def _on_test(rows, model, depth, labels) -> bool:
    return any(r.get("model_selection_on_test") for r in rows
               if r["model"] == model and r["depth"] == depth and r.get("labels", "exact") == labels)


def dose_of(condition: str) -> tuple[str, float] | None:
    """'kinect_v1@2' -> ('kinect_v1', 2.0), 'twin:kinect_v1@2' -> ('twin:kinect_v1', 2.0): a plain
    noise-scaled condition lies on a dose axis;
    anything with effects switched off, near mode or no scale is categorical (None)."""
    m = re.fullmatch(r"((?:twin:)?[A-Za-z0-9_]+)@([0-9.]+)", condition)
    return (m.group(1), float(m.group(2))) if m else None


def short_label(condition: str) -> str:
    """A condition as a plot names it: a sensor profile by its file name, not its whole path."""
    return re.sub(r"profile=[^,:]*?([^/,:]+)(?=$|[,:])", r"profile=\1", condition)


def _reference_level(ax, rows, reference, series, key, colours) -> None:
    """The reference condition's mean as a level across the dose panel (dashed, dotted, ... per
    label condition), its interval shaded."""
    labels = list(dict.fromkeys(lab for _, lab in series))
    for (m, lab), c in zip(series, colours):
        mu, h, _ = mean_ci(cell_values(rows, m, reference, lab, key).values())
        if np.isfinite(mu):
            ax.axhline(mu, color=c, ls=["--", ":", "-.", (0, (5, 1))][labels.index(lab) % 4], lw=1.2, alpha=0.8,
                       label=f"{reference}" + ("" if len(series) == 1 else f" ({m}, {lab})"))
            if np.isfinite(h):
                ax.axhspan(mu - h, mu + h, color=c, alpha=0.08)


def plot_results(rows: list[dict], conditions: list[str], models: list[str], labels: list[str], path: Path,
                 reference: str | None = None) -> None:
    """Rows: the median errors (and, with --refine, after ICP); left: the noise scale on a numeric
    axis (one line per model, the named reference condition as a dashed level with its interval
    shaded); right: named conditions as points, not joined. Bars: 95 % CI."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    have = {k for r in rows for k, v in r.items() if np.isfinite(_num(v))}
    keys = [k for k in ("median_translation_m", "median_rotation_deg", "refined_median_translation_m",
                        "refined_within_5cm_5deg", "refined_success_median_translation_m") if k in have]
    dosed = [c for c in conditions if dose_of(c)]
    named = [c for c in conditions if not dose_of(c)]
    ncols = (1 if dosed else 0) + (1 if named else 0)
    fig, axes = plt.subplots(len(keys), ncols, figsize=(6.5 * ncols, 3.2 * len(keys)), squeeze=False,
                             sharey="row", gridspec_kw={"width_ratios": [1.6, 1][:ncols] if ncols == 2 else [1]})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = ["-", "--", ":", "-."]
    series = [(m, lab) for m in models for lab in labels]
    for i, key in enumerate(keys):
        unit = "m" if key.endswith("_m") else "deg"
        what = ("after ICP: " if key.startswith("refined") else "") + \
            ("median translation" if unit == "m" else "median rotation")
        ylabel = f"{what} error ({unit})"
        if key == "refined_within_5cm_5deg":  # ICP either locks on or not: the share says how often
            ylabel = "after ICP: share of frames\nwithin 5 cm and 5 deg"
        elif key == "refined_success_median_translation_m":  # and how precisely where it did
            ylabel = "after ICP, frames within 5 cm, 5 deg:\nmedian translation error (m)"
        col = 0
        if dosed:
            ax = axes[i, col]
            for m, lab in series:
                pts = sorted((dose_of(c)[1], c) for c in dosed)
                st = [mean_ci(cell_values(rows, m, c, lab, key).values()) for _, c in pts]
                shift = (labels.index(lab) - (len(labels) - 1) / 2) * 0.015 * max(dose_of(c)[1] for c in dosed)
                x = np.array([p[0] for p in pts]) + shift  # label conditions side by side, not on top
                y = np.array([s[0] for s in st])
                e = np.nan_to_num(np.array([s[1] for s in st]))
                ok = np.isfinite(y)
                if ok.any():
                    ax.errorbar(x[ok], y[ok], yerr=e[ok], marker="os^D"[labels.index(lab) % 4], capsize=3,
                                color=colours[models.index(m) % 10],
                                ls=styles[labels.index(lab) % 4],
                                label=m if len(labels) == 1 else f"{m}, labels {lab}")
            if reference in named:
                _reference_level(ax, rows, reference, series, key, [colours[models.index(m) % 10] for m, _ in series])
            top = max(max(dose_of(c)[1] for c in dosed), 1.0)
            ax.set_xlim(-0.05 * top - 0.1, 1.05 * top + 0.1)  # noise scale >= 0, from 0
            ax.set_xlabel(f"noise scale ({', '.join(sorted({dose_of(c)[0] for c in dosed}))}; 1 = Kinect v1)")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.legend(fontsize=8)
            col += 1
        if named:
            ax = axes[i, col]
            n = len(series)
            for k, (m, lab) in enumerate(series):
                st = [mean_ci(cell_values(rows, m, c, lab, key).values()) for c in named]
                x = np.arange(len(named)) + (k - (n - 1) / 2) * 0.6 / max(n, 1)
                y = np.array([s[0] for s in st])
                e = np.nan_to_num(np.array([s[1] for s in st]))
                ok = np.isfinite(y)
                if ok.any():  # points only: categories are not a continuum
                    ax.errorbar(x[ok], y[ok], yerr=e[ok], marker="os^D"[labels.index(lab) % 4], ls="none", capsize=3,
                                color=colours[models.index(m) % 10],
                                label=m if len(labels) == 1 else f"{m}, labels {lab}")
            ax.set_xticks(np.arange(len(named)), [short_label(c) for c in named], rotation=25, ha="right", fontsize=8)
            ax.set_xlim(-0.6, len(named) - 0.4)
            ax.grid(alpha=0.3, axis="y")
            if not dosed:
                ax.set_ylabel(ylabel)
                if i == 0:
                    ax.legend(fontsize=8)
    fig.suptitle("localisation error against depth quality (bars: 95 % CI over seeds)")
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.25 / len(keys)))  # room for the title above the first row
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


SELECTION_KEYS = ("val_split", "model_selection_on_test", "pretrained_used", "validation")


def selection_of(metrics: dict) -> dict:
    """How a cell's best.pt was selected and initialised (from its metrics.json), for the notes."""
    v = metrics.get("validation")
    return {"val_split": metrics.get("val_split", "unknown"),
            "model_selection_on_test": bool(metrics.get("model_selection_on_test", False)),
            "pretrained_used": metrics.get("pretrained_used", "unknown"),
            "validation": v.get("description") if isinstance(v, dict) else None}


def _success_from_predictions(path: Path) -> dict:
    """The refined_success_* metrics of a cell evaluated before they existed, from its predictions.csv."""
    from fusionloc.evaluation.refine import success_precision

    with open(path, newline="") as f:
        r = list(csv.DictReader(f))
    return success_precision([float(x["translation_error_refined_m"]) for x in r],
                             [float(x["rotation_error_refined_deg"]) for x in r])


def collect_rows(out: Path) -> list[dict]:
    """Every finished cell's row (runs/<depth>/<labels>/<model>/seed<N>/row.json); rows written
    before they carried the selection keys get them from the cell's eval_test/metrics.json."""
    rows = []
    for p in sorted(Path(out).glob("runs/**/row.json")):
        row = json.loads(p.read_text())
        ev = p.parent / "eval_test" / "metrics.json"
        if any(k not in row for k in SELECTION_KEYS) and ev.is_file():
            row.update({k: v for k, v in selection_of(json.loads(ev.read_text())).items() if k not in row})
        icp = p.parent / "eval_test_icp" / "predictions.csv"
        if "refined_success_median_translation_m" not in row and icp.is_file():
            row.update(_success_from_predictions(icp))
        rows.append(row)
    return rows


def results_summary(rows: list[dict], conditions: list[str], models: list[str], labels: list[str],
                    reference: str | None) -> dict:
    """results.json: every row, and per (model, depth, labels) cell the mean, 95 % half-width and n of
    every metric, with the difference to the reference paired by seed (null where undefined)."""
    def num(x):
        return float(x) if np.isfinite(x) else None

    keys = [k for k in (*METRIC_KEYS, *REFINED_KEYS, "valid_depth", "twin_no_surface")
            if any(np.isfinite(_num(r.get(k))) for r in rows)]
    cells = []
    for c in conditions:
        for lab in labels:
            for m in models:
                if not any(r["model"] == m and r["depth"] == c and r.get("labels", "exact") == lab for r in rows):
                    continue
                cell = {"model": m, "depth": c, "labels": lab, "metrics": {}}
                for k in keys:
                    mu, h, n = mean_ci(cell_values(rows, m, c, lab, k).values())
                    entry = {"mean": num(mu), "ci95": num(h), "n": n}
                    if reference and reference in conditions and c != reference:
                        d, dh, dn = paired_difference(rows, m, c, reference, lab, k)
                        entry["minus_reference"] = {"mean": num(d), "ci95": num(dh), "n": dn}
                    cell["metrics"][k] = entry
                cells.append(cell)
    return {"reference": reference, "conditions": conditions, "models": models, "labels": labels,
            "interval": "95 % Student t over seeds", "cells": cells, "rows": rows}


def write_results(out: Path, rows: list[dict], conditions: list[str], models: list[str], labels: list[str],
                  reference: str | None) -> None:
    key = {(c, lab, m): k for k, (c, lab, m) in enumerate((c, lab, m) for c in conditions for lab in labels
                                                          for m in models)}
    rows = sorted(rows, key=lambda r: (key.get((r["depth"], r.get("labels", "exact"), r["model"]), 1 << 30),
                                       int(r["seed"])))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=RESULT_COLUMNS, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "results.csv", buf.getvalue())
    atomic_write_text(out / "results.md", results_table(rows, conditions, models, labels, reference))
    atomic_write_json(out / "results.json", results_summary(rows, conditions, models, labels, reference))
    if rows:
        plot_results(rows, conditions, models, labels, out / "results.png", reference)
