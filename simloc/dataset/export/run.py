"""`simloc export`: a dataset in the 7-Scenes layout written in another format, into a locked
output folder with an `EXPORT.json` that says what it holds (resumable, refuses other exports)."""

from __future__ import annotations

import datetime
import json
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import simloc
from simloc.dataset.export.base import Exporter, exporter
from simloc.dataset.export.source import SPLITS, ExportSource
from simloc.errors import SimlocError
from simloc.format import atomic_write_json
from simloc.format.lock import acquire, lock_files
from simloc.format.progress import progress as show_progress

MARKER = "EXPORT.json"


@dataclass
class ExportConfig:
    data: str
    format: str
    out: str
    split: str = "all"
    force: bool = False
    resume: bool = False
    workers: int = 2  # threads (PNG coding and file I/O release the GIL)
    points_per_frame: int = 20  # colmap: pixels per frame sampled into points3D.txt
    progress: bool = True


def _read_marker(path: Path) -> dict:
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SimlocError(f"{path}: cannot parse the export description ({e})") from None
    if not isinstance(m, dict) or not isinstance(m.get("format"), str):
        raise SimlocError(f"{path}: field 'format': expected the name of an export format")
    return m


def check_output(out: Path, cfg: ExportConfig, src: ExportSource) -> str:
    """'fresh' (empty or new folder), 'resume' or 'replace'; refuses a folder that holds anything
    else than this export, with the reason in one line."""
    if out.exists() and not out.is_dir():
        raise SimlocError(f"--out {out}: exists and is not a folder")
    if not out.exists() or not (set(p.name for p in out.iterdir()) - lock_files(out)):
        if cfg.resume:
            raise SimlocError(f"--out {out}: --resume, but the folder holds no export to continue")
        return "fresh"
    marker = out / MARKER
    if not marker.is_file():
        raise SimlocError(f"--out {out}: the folder is not empty and holds no simloc export ({MARKER}); "
                          f"simloc export writes into an empty folder or one of its own exports")
    m = _read_marker(marker)
    if m["format"] != cfg.format:
        raise SimlocError(f"--out {out}: holds a {m['format']} export ({MARKER}); --format {cfg.format} does not "
                          f"write into another export (choose another --out)")
    same = m.get("source") == str(src.root.resolve()) and m.get("split") == cfg.split
    if cfg.resume:
        if not same:
            raise SimlocError(f"--out {out}: --resume, but it holds the export of {m.get('source')} "
                              f"(--split {m.get('split')}), not of {src.root.resolve()} (--split {cfg.split})")
        return "resume"
    if cfg.force:
        return "replace"
    state = "complete" if m.get("complete") else "incomplete"
    raise SimlocError(f"--out {out}: already holds a {state} {m['format']} export of {m.get('source')}; "
                      f"use --resume to continue it or --force to replace it")


def _remove_previous(out: Path, ex: Exporter, src: ExportSource, m: dict) -> None:
    """--force: remove what an earlier export of this format wrote (its entries and EXPORT.json)."""
    names = set(m.get("entries") or []) | set(ex.entries(src))
    for name in sorted(names):
        p = out / name
        if "/" in name or name in ("", ".", ".."):
            continue
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    (out / MARKER).unlink(missing_ok=True)


def export(cfg: ExportConfig) -> dict:
    """Export `cfg.data` as `cfg.format` into `cfg.out`; returns the EXPORT.json contents."""
    if cfg.resume and cfg.force:
        raise SimlocError("--resume and --force exclude each other")
    if cfg.workers < 1:
        raise SimlocError(f"--workers {cfg.workers}: expected a positive number of threads")
    ex = exporter(cfg.format, points_per_frame=cfg.points_per_frame)
    if cfg.split not in SPLITS:
        raise SimlocError(f"--split {cfg.split!r}: expected one of {', '.join(SPLITS)}")
    src = ExportSource(cfg.data, cfg.split, cfg.format, ex.needs_depth)
    ex.check(src)
    out = Path(cfg.out)
    if out.resolve() == src.root.resolve() or src.root.resolve() in out.resolve().parents:
        raise SimlocError(f"--out {out}: lies inside the dataset {src.root}; choose a folder outside it")
    mode = check_output(out, cfg, src)
    with acquire(out, "simloc export"):
        mode = check_output(out, cfg, src)  # again, now that no one else writes it
        if mode == "replace":
            _remove_previous(out, ex, src, _read_marker(out / MARKER))
        info = {"format": cfg.format, "source": str(src.root.resolve()), "split": cfg.split,
                "frames": len(src.frames), "camera": "colour (depth registered to it; poses of the colour camera)"
                if cfg.format != "kapture" else "rig (depth camera and colour camera)",
                "registered_rig": src.rig.registered, "scene_coords_from": src.coords_from, "fps": src.fps,
                "entries": list(ex.entries(src)), "simloc_version": simloc.__version__,
                "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), "complete": False}
        atomic_write_json(out / MARKER, info)
        todo = [f for f in src.frames if mode != "resume" or not ex.done_path(out, src, f).is_file()]
        records = {}
        bar = show_progress(total=len(todo), desc=f"export {cfg.format}", unit="frame", disable=not cfg.progress)
        with ThreadPoolExecutor(cfg.workers) as pool, bar:
            for f, rec in zip(todo, pool.map(lambda f: ex.write_frame(out, src, f), todo)):
                records[f] = rec
                bar.update()
        done = [records[f] if f in records else ex.frame_record(src, f) for f in src.frames]
        info.update(ex.finish(out, src, done))
        info.update(complete=True, written=len(todo), skipped=len(src.frames) - len(todo))
        atomic_write_json(out / MARKER, info)
    return info
