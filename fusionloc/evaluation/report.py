"""`fusionloc report`: a Markdown table like the paper's Table II (median translation m,
rotation deg per scene and model) from eval folders, with the paper's own numbers beside
ours when the data is the real 7-Scenes. Also writes report.csv and report.json.

An eval of last.pt (`checkpoint_kind` last, as `fusionloc protocol` writes into
eval_test_last) is paired with its run's best.pt row and shown in its own columns. Cells of
checkpoints selected on the test split are marked, and the notes say how each model's image
backbone was initialised."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from fusionloc.data.checks import check_metrics, naming_path
from fusionloc.errors import FusionlocError
from simloc.format import atomic_write_json, atomic_write_text

# The paper's Table II (real 7-Scenes): (median translation m, median rotation deg)
PAPER = {
    "depth_posenet": {"chess": (0.33, 13.1), "fire": (0.53, 19.9), "heads": (0.23, 14.5),
                      "office": (0.43, 18.0), "pumpkin": (0.44, 10.0),
                      "redkitchen": (0.69, 17.0), "stairs": (0.51, 14.4)},
    "pointnet_pose": {"chess": (0.19, 5.22), "fire": (0.46, 14.2), "heads": (0.35, 11.2),
                      "office": (0.36, 13.4), "pumpkin": (0.34, 8.36),
                      "redkitchen": (0.32, 10.5), "stairs": (0.44, 16.1)},
    "fusionloc": {"chess": (0.14, 4.79), "fire": (0.31, 10.7), "heads": (0.15, 13.0),
                  "office": (0.22, 6.13), "pumpkin": (0.21, 3.83), "redkitchen": (0.24, 7.14),
                  "stairs": (0.35, 11.0)},
}
MODEL_ORDER = ["depth_posenet", "pointnet_pose", "fusionloc", "posenet", "rgbd_posenet"]
LABELS = {"depth_posenet": "Depth-only PoseNet", "pointnet_pose": "PointNet-Pose",
          "fusionloc": "FusionLoc", "posenet": "PoseNet (RGB)", "rgbd_posenet": "RGB-D PoseNet"}


def find_metrics(paths: list[str | Path]) -> list[Path]:
    """metrics.json files in or under the given run / eval folders (or the files themselves)."""
    found = []
    for p in map(Path, paths):
        if p.is_file() and p.name == "metrics.json":
            found.append(p)
        elif p.is_dir():
            found += sorted(p.rglob("metrics.json"))
        else:
            raise FusionlocError(f"{p}: neither a folder nor a metrics.json")
    if not found:
        raise FusionlocError(f"no metrics.json under {', '.join(map(str, paths))}; run fusionloc eval first")
    return found


def read_metrics(path: str | Path) -> dict:
    """A metrics.json written by `fusionloc eval`, checked against its expected shape.
    Raises FusionlocError naming the file (and the field) when it is unreadable or malformed."""
    path = Path(path)
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise FusionlocError(f"{path}: cannot read metrics ({e})") from None
    check_metrics(m, str(path))
    return m


def collect(paths: list[str | Path]) -> list[dict]:
    rows = []
    for f in find_metrics(paths):
        m = read_metrics(f)
        ds = m.get("dataset", {})
        rows.append({"scene": ds.get("scene", f.parent.name), "synthetic": ds.get("synthetic", True),
                     "model": m.get("model", "?"), "split": m.get("split", "test"),
                     "checkpoint_kind": m.get("checkpoint_kind", Path(str(m.get("checkpoint", "best"))).stem),
                     "val_split": m.get("val_split", "unknown"),
                     "model_selection_on_test": bool(m.get("model_selection_on_test", False)),
                     "pretrained_used": m.get("pretrained_used", "unknown"),
                     "extra_train": extra_train_text(m.get("extra_data")),
                     "extra_ratio_used": m.get("extra_ratio_used"),
                     "median_translation_m": m["median_translation_m"],
                     "median_rotation_deg": m["median_rotation_deg"],
                     "mean_translation_m": m["mean_translation_m"],
                     "mean_rotation_deg": m["mean_rotation_deg"],
                     "baseline_m": m.get("baseline_mean_position_median_translation_m"),
                     "within_10cm_10deg": m.get("within_10cm_10deg"),
                     "frames": m.get("frames"), "source": str(f),
                     "_path": ds.get("path")})
    return pair_last(rows)


def extra_train_text(extra) -> str:
    """metrics.json's extra_data as one report cell: 'PATH (N frames, twin of SRC); ...', '' without."""
    parts = []
    for e in extra or []:
        if not isinstance(e, dict):
            continue
        twin = e.get("twin") or {}
        src = twin.get("source") if isinstance(twin, dict) else None
        src = src.get("data") if isinstance(src, dict) else src
        parts.append(f"{e.get('path', '?')} ({e.get('frames', '?')} frames"
                     + (f", twin of {src}" if src else "") + ")")
    return "; ".join(parts)


LAST_KEYS = ("median_translation_m", "median_rotation_deg", "epoch")


def pair_last(rows: list[dict]) -> list[dict]:
    """Fold each last.pt row into the best.pt row of the same data, model and split, as
    last_median_translation_m, last_median_rotation_deg and last_source; a last.pt row with
    no best.pt beside it stays a row of its own."""
    def key(r):
        return r["scene"], r["model"], r["split"], r.get("_path")

    best = {key(r): r for r in rows if r["checkpoint_kind"] != "last"}
    out = []
    for r in rows:
        b = best.get(key(r)) if r["checkpoint_kind"] == "last" else None
        if b is None:
            out.append(r)
            continue
        b["last_median_translation_m"] = r["median_translation_m"]
        b["last_median_rotation_deg"] = r["median_rotation_deg"]
        b["last_source"] = r["source"]
    for r in out:
        r.setdefault("last_median_translation_m", None)
        r.setdefault("last_median_rotation_deg", None)
        r.setdefault("last_source", None)
        r.pop("_path", None)
    return out


def _cell(t, r) -> str:
    return "-" if t is None else f"{t:.2f} m, {r:.2f}°"


TEST_MARK = "†"


def _mark(row: dict | None) -> str:
    return f" {TEST_MARK}" if row and row.get("model_selection_on_test") else ""


def table_notes(rows: list[dict]) -> str:
    """The lines under a table: which cells were selected on the test split, and how each
    model's image backbone was initialised."""
    lines = []
    if any(r.get("model_selection_on_test") for r in rows):
        lines.append(f"{TEST_MARK} best.pt selected on the test split (`--val-split test`): "
                     "its test error is optimistic.")
    extra = sorted({(r["model"], r.get("extra_train") or "", r.get("extra_ratio_used")) for r in rows
                    if r.get("extra_train")})
    for m, what, ratio in extra:
        share = f", {100 * float(ratio):.0f} % of each batch" if ratio is not None else ""
        lines.append(f"{LABELS.get(m, m)} trained with extra data (`--extra-train`): {what}{share}.")
    init: dict[str, set] = {}
    for r in rows:
        init.setdefault(r["model"], set()).add(str(r.get("pretrained_used", "unknown")))
    if init:
        lines.append("Image backbone initialisation: " + "; ".join(
            f"{LABELS.get(m, m)}: {', '.join(sorted(v))}" for m, v in sorted(init.items())) + ".")
    return "\n".join(lines) + ("\n" if lines else "")


def make_table(rows: list[dict]) -> str:
    """Markdown: one row per scene, one column per model (ours, and the paper's beside it for
    real 7-Scenes scenes), an average row."""
    models = sorted({r["model"] for r in rows},
                    key=lambda m: (MODEL_ORDER.index(m) if m in MODEL_ORDER else 99, m))
    scenes = sorted({r["scene"] for r in rows})
    real = {r["scene"] for r in rows if not r["synthetic"]}
    by = {(r["scene"], r["model"]): r for r in rows}
    with_paper = [m for m in models if m in PAPER and any(s in PAPER[m] for s in real)]
    with_last = {r["model"] for r in rows if r.get("last_median_translation_m") is not None}
    head = ["scene"]
    for m in models:
        head.append(f"{LABELS.get(m, m)} (ours)")
        if m in with_last:
            head.append(f"{LABELS.get(m, m)} (ours, last.pt)")
        if m in with_paper:
            head.append(f"{LABELS.get(m, m)} (paper)")
    head.append("mean-position baseline")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    sums: dict[str, list] = {h: [] for h in head[1:]}
    for s in scenes:
        cells = [s + (" (synthetic)" if s not in real else "")]
        for m in models:
            r = by.get((s, m))
            cells.append(_cell(r and r["median_translation_m"], r and r["median_rotation_deg"])
                         + _mark(r))
            if r:
                sums[f"{LABELS.get(m, m)} (ours)"].append((r["median_translation_m"],
                                                           r["median_rotation_deg"]))
            if m in with_last:
                lt = r and r.get("last_median_translation_m")
                cells.append(_cell(lt, r and r.get("last_median_rotation_deg")))
                if lt is not None:
                    sums[f"{LABELS.get(m, m)} (ours, last.pt)"].append(
                        (lt, r["last_median_rotation_deg"]))
            if m in with_paper:
                p = PAPER[m].get(s) if s in real else None
                cells.append(_cell(*(p or (None, None))))
                if p:
                    sums[f"{LABELS.get(m, m)} (paper)"].append(p)
        base = [by[(s, m)]["baseline_m"] for m in models if (s, m) in by and by[(s, m)]["baseline_m"]]
        cells.append(f"{base[0]:.2f} m" if base else "-")
        lines.append("| " + " | ".join(cells) + " |")
    if len(scenes) > 1:
        cells = ["**average**"]
        for h in head[1:-1]:
            v = sums[h]
            cells.append(_cell(float(np.mean([a for a, _ in v])), float(np.mean([b for _, b in v])))
                         if v else "-")
        cells.append("")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_report(paths: list[str | Path], out: str | Path) -> Path:
    """Write report.md, report.csv and report.json into folder `out`; returns report.md."""
    rows = collect(paths)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md = ("# Median pose errors (translation m, rotation deg) on the test splits\n\n"
          + make_table(rows)
          + "\nThe mean-position baseline always predicts the mean training position.\n"
          + table_notes(rows))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    with naming_path(out, "write the report into"):  # e.g. disk full
        atomic_write_text(out / "report.md", md)
        atomic_write_text(out / "report.csv", buf.getvalue())
        atomic_write_json(out / "report.json", rows)
    return out / "report.md"
