"""Checks made at fusionloc's boundary before any expensive step: the records it reads
(metrics.json, checkpoint dicts) against their expected shape, and output
folders that must be writable. Each failure is one `FusionlocError` naming the file and the
field (or the flag and the folder) and what was expected.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from fusionloc.errors import FusionlocError


class RecordShapeError(FusionlocError, ValueError):
    """A JSON file or checkpoint dict is not of the shape fusionloc expects."""


# Expected shapes: field -> type (or tuple of types); `None` in a tuple allows null.
NUMBER = (int, float)
METRICS_FIELDS = {
    "frames": int,
    "median_translation_m": NUMBER,
    "median_rotation_deg": NUMBER,
    "mean_translation_m": NUMBER,
    "mean_rotation_deg": NUMBER,
}
METRICS_OPTIONAL = {
    "model": str, "split": str, "dataset": dict,
    "baseline_mean_position_median_translation_m": (*NUMBER, type(None)),
    "within_10cm_10deg": (*NUMBER, type(None)),
}
CHECKPOINT_FIELDS = {"model": str, "model_config": dict, "data_config": dict,
                     "normalization": dict, "state_dict": dict}
CHECKPOINT_OPTIONAL = {"rig": dict, "epoch": int, "seed": int, "metrics": dict,
                       "best": (dict, type(None)), "train_config": dict, "world_frame": str}
NORMALIZATION_FIELDS = {"mean": (list, tuple), "scale": NUMBER}


def _type_name(t) -> str:
    ts = t if isinstance(t, tuple) else (t,)
    if int in ts and float in ts:  # a number: integer or float
        ts = tuple(x for x in ts if x is not int)
    names = {int: "an integer", float: "a number", str: "a string", dict: "an object",
             list: "a list", tuple: "a list", bool: "true/false", type(None): "null"}
    return " or ".join(dict.fromkeys(names.get(x, x.__name__) for x in ts))


def _json_type(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "true/false",
            type(None): "null", int: "an integer", float: "a number"}.get(type(v), type(v).__name__)


def check_record(obj, source: str, required: dict, optional: dict | None = None,
                 what: str = "a JSON object") -> dict:
    """`obj` is a dict holding every `required` field (and any `optional` one present) with
    a value of its type; returns obj. Raises RecordShapeError "SOURCE: field 'F' must be
    TYPE, got ..." (booleans are not numbers here)."""
    if not isinstance(obj, dict):
        raise RecordShapeError(f"{source}: expected {what}, got {_json_type(obj)}")
    for fields, needed in ((required, True), (optional or {}, False)):
        for key, t in fields.items():
            if key not in obj:
                if needed:
                    raise RecordShapeError(f"{source}: field {key!r} is missing")
                continue
            v = obj[key]
            ts = t if isinstance(t, tuple) else (t,)
            if (isinstance(v, bool) and bool not in ts) or not isinstance(v, ts):
                raise RecordShapeError(
                    f"{source}: field {key!r} must be {_type_name(t)}, got {_json_type(v)} {v!r:.40}")
    return obj


def check_metrics(obj, source: str) -> dict:
    """A metrics.json as `fusionloc eval` writes it."""
    return check_record(obj, source, METRICS_FIELDS, METRICS_OPTIONAL,
                        what="an object of metrics (as fusionloc eval writes)")


def check_checkpoint_dict(obj, source: str) -> dict:
    """A checkpoint dict as `fusionloc train` writes it (model, configs, normalisation, weights)."""
    check_record(obj, source, CHECKPOINT_FIELDS, CHECKPOINT_OPTIONAL, what="a checkpoint dict")
    norm = check_record(obj["normalization"], f"{source}: normalization", NORMALIZATION_FIELDS)
    mean = norm["mean"]
    if len(mean) != 3 or not all(isinstance(v, NUMBER) and not isinstance(v, bool) for v in mean):
        raise RecordShapeError(f"{source}: field 'normalization.mean' must be 3 numbers, got {mean!r:.60}")
    return obj


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """`path` is (or can be made as) a writable folder: its nearest existing ancestor is a
    folder in which a file can be created (probed with a temporary file that is removed at
    once, so nothing is left behind). Raises FusionlocError naming the flag and the folder."""
    path = Path(path)
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise FusionlocError(f"{flag} {path}: {probe} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as e:
        why = "read-only file system" if e.errno == errno.EROFS else (e.strerror or type(e).__name__)
        raise FusionlocError(f"{flag} {path}: cannot write in {probe} ({why})") from None
    return path


@contextmanager
def naming_path(path: str | os.PathLike, what: str = "write") -> Iterator[None]:
    """Re-raise an OSError that names no file (a full disk: `[Errno 28] No space left on
    device`) as the same error naming `path`, so the user knows where it happened."""
    try:
        yield
    except OSError as e:
        if e.filename is not None or e.errno is None:
            raise
        raise OSError(e.errno, f"cannot {what} ({e.strerror or e})", str(path)) from None
