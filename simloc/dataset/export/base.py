"""The exporter interface and the registry of export formats (`simloc export --format NAME`).

An exporter writes one frame at a time (any order, from worker threads; every file atomically,
the frame's `done_path` last, so that `--resume` can tell which frames are complete), then the
files that describe all frames (`finish`). A new format is one module with a class and `@register`.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from simloc.dataset.export.source import ExportFrame, ExportSource
from simloc.errors import SimlocError
from simloc.format import DEPTH_INVALID, atomic_write_bytes, encode_depth_mm, encode_png

FORMATS: dict[str, type[Exporter]] = {}


def register(cls):
    FORMATS[cls.name] = cls
    return cls


def exporter(name: str, **options) -> Exporter:
    """An exporter by format name; an unknown name raises a SimlocError listing the known ones."""
    if name not in FORMATS:
        raise SimlocError(f"--format {name!r}: unknown export format; expected one of {', '.join(sorted(FORMATS))}")
    return FORMATS[name](**options)


class Exporter:
    name = ""
    needs_depth = False
    summary = ""

    def __init__(self, **options):
        self.options = options

    def entries(self, src: ExportSource) -> tuple[str, ...]:
        """Top-level names this export writes into the output folder (what --force removes)."""
        raise NotImplementedError

    def check(self, src: ExportSource) -> None:
        """Refuse a dataset this format cannot hold (SimlocError), before anything is written."""

    def done_path(self, out: Path, src: ExportSource, frame: ExportFrame) -> Path:
        """The file written last for `frame`: when it exists, the frame is complete."""
        raise NotImplementedError

    def write_frame(self, out: Path, src: ExportSource, frame: ExportFrame):
        """Write the files of one frame; returns what `finish` needs of it (or None)."""
        raise NotImplementedError

    def frame_record(self, src: ExportSource, frame: ExportFrame):
        """What `write_frame` returns, for a frame written by an earlier run (--resume)."""
        return None

    def finish(self, out: Path, src: ExportSource, records: list) -> dict:
        """Write the files that describe every frame; returns facts for EXPORT.json."""
        return {}


def depth_png_bytes(depth_m: np.ndarray, scale: float = 1000.0) -> bytes:
    """uint16 PNG of depth in metres at `scale` units per metre, 0 = invalid (as ACE, DSAC* and TUM read it)."""
    mm = encode_depth_mm(np.asarray(depth_m, np.float32) * np.float32(scale / 1000.0))
    mm[mm == DEPTH_INVALID] = 0
    return encode_png(mm, rgb=False)


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)
