"""A run folder's files: which ones make a run (so that a new training refuses to write over
them without --resume or --force), and metrics.csv, one row per epoch under one header with
every column (empty cells where an epoch has no validation), plus TensorBoard events when
`tensorboard` is installed.
"""

from __future__ import annotations

import csv
import io
import math
import shutil
from pathlib import Path

from simloc.format import atomic_write_text

# Files and folders that `fusionloc train` writes into a run folder; --force removes these only.
RUN_FILES = ("config.json", "metrics.csv", "last.pt", "best.pt", "best.json", "tensorboard")

VAL_KEYS = ("frames", "median_translation_m", "median_rotation_deg", "mean_translation_m",
            "mean_rotation_deg", "within_5cm_5deg", "within_10cm_10deg", "within_25cm_25deg")
# the validation fields of the old ragged rows, in the order they were written
OLD_VAL_KEYS = VAL_KEYS[1:]
COLUMNS = ("epoch", "train_loss", "train_samples_per_s", "train_steps", "lr", "beta", "gamma",
           *(f"val_{k}" for k in VAL_KEYS), "epoch_time_s")


def existing_run_files(out: Path) -> list[str]:
    """Names of the run files already in `out` (empty when it is missing or holds none)."""
    if not out.is_dir():
        return []
    return [name for name in RUN_FILES if (out / name).exists()]


# what a run writes before its first checkpoint (a run holding only these never saved a model)
BEFORE_CHECKPOINT = {"config.json", "metrics.csv", "tensorboard"}


def unstarted(out: Path) -> bool:
    """Whether `out` holds run files but only those written before the first checkpoint (a run
    stopped by a full disk or an error in its first epoch): it is started again, not refused."""
    found = set(existing_run_files(out))
    return bool(found) and found <= BEFORE_CHECKPOINT


def run_folder_problem(out: Path, resume: bool, force: bool) -> str | None:
    """Why training into `out` must not start (None when it may): `out` is a file; it holds a
    run (any of RUN_FILES) and neither resume nor force is given; or resume is asked for
    without a last.pt. A run that wrote no checkpoint (`unstarted`) may always start again."""
    if out.exists() and not out.is_dir():
        return f"--out {out}: exists and is not a folder"
    found = existing_run_files(out)
    if found and unstarted(out):  # no checkpoint yet: nothing to continue, nothing to lose
        return None
    if resume:
        if not (out / "last.pt").is_file():
            return (f"--resume: {out / 'last.pt'}: checkpoint not found"
                    + (f" (the folder holds {', '.join(found)})" if found else ""))
        return None
    if found and not force:
        return (f"--out {out} already holds a run ({', '.join(found)}); pass --resume to "
                "continue it, --force to train over it, or another --out")
    return None


def remove_run_files(out: Path) -> list[str]:
    """Delete the run files (RUN_FILES only) in `out`, for --force; nothing else in it.
    Returns the names removed."""
    found = existing_run_files(out)
    for name in found:
        p = out / name
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    return found


class MetricsLog:
    """metrics.csv with the fixed COLUMNS. Rows from an older layout (a header without the
    validation columns) are rewritten under the full header when the log is opened."""

    def __init__(self, path: Path, keep_epochs: int | None = None):
        """keep_epochs: when resuming, rows of later epochs (written after the checkpoint the
        run resumes from) are dropped."""
        self.path = path
        if path.is_file():
            rows = self.read(path)
            if keep_epochs is not None:
                rows = [r for r in rows if _int(r.get("epoch")) <= keep_epochs]
            self._write_all(rows)

    @staticmethod
    def read(path: Path) -> list[dict]:
        """Rows as dicts. Also reads the ragged layout written before the header had every
        column: a header without validation columns, and rows with validation carrying its
        seven values between `gamma` and `epoch_time_s`."""
        with open(path, newline="") as f:
            lines = list(csv.reader(f))
        if not lines:
            return []
        head, rows = lines[0], []
        for values in lines[1:]:
            names = head
            if len(values) == len(head) + len(OLD_VAL_KEYS) and head[-1] == "epoch_time_s":
                names = [*head[:-1], *(f"val_{k}" for k in OLD_VAL_KEYS), head[-1]]
            rows.append(dict(zip(names, values)))
        return rows

    def _write_all(self, rows: list[dict]) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore", restval="")
        w.writeheader()
        w.writerows(rows)
        atomic_write_text(self.path, buf.getvalue())

    def append(self, row: dict) -> None:
        unknown = set(row) - set(COLUMNS)
        if unknown:
            raise ValueError(f"metrics.csv has no columns {sorted(unknown)}")
        new = not self.path.exists()
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS, restval="")
            if new:
                w.writeheader()
            w.writerow({k: _fmt(v) for k, v in row.items()})


def _int(v) -> int:
    try:
        return int(v)
    except (TypeError, ValueError):
        return 0


def _fmt(v):
    return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def tensorboard_writer(out: Path):
    """A SummaryWriter into out/tensorboard, or None when tensorboard is not installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard not installed
        return None
    return SummaryWriter(str(out / "tensorboard"))
