"""What `simloc render` and `simloc degrade` share: an output folder taken under lock and checked
against what is already in it, the frames cut into chunks with finished ones skipped, a pool of
spawned worker processes, and the manifest's "complete" flag.

A job's files depend only on (seed, sequence, frame), so whatever the chunking, the number of
workers or an interruption, a finished folder holds the same bytes. A frame is finished when the
job's `done(seq, index)` says so (its pose file, written last, exists).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
from collections.abc import Callable, Iterator
from pathlib import Path

from simloc.errors import SimlocError
from simloc.format import atomic_write_json, sequence_dir_name
from simloc.format.lock import acquire, lock_files
from simloc.format.manifest import MANIFEST, check_manifest, manifest_files, read_manifest

Chunk = tuple[int, int, int]  # (sequence, first frame, stop)


def folder_entries(out: Path) -> list[Path]:
    """What a folder holds, lock files left out ([] when it does not exist)."""
    if not out.is_dir():
        return []
    locks = lock_files(out)
    return [p for p in out.iterdir() if p.name not in locks]


def plan_chunks(frames: dict[int, int], chunk: int, done: Callable[[int, int], bool]) -> tuple[list[Chunk], int]:
    """Chunks of at most `chunk` frames per sequence that still hold unfinished frames.

    A chunk starts at its first unfinished frame (frames after it are redone: each is
    deterministic). Returns (chunks, number of finished frames skipped).
    """
    tasks, skipped = [], 0
    for seq, n in frames.items():
        for a in range(0, n, chunk):
            b = min(n, a + chunk)
            first = next((k for k in range(a, b) if not done(seq, k)), None)
            if first is None:
                skipped += b - a
                continue
            skipped += first - a
            tasks.append((seq, first, b))
    return tasks, skipped


def run_chunks(work: Callable, tasks: list, size: Callable[[object], int], workers: int, init: Callable,
               initargs: tuple, bar=None, close: Callable[[], None] | None = None,
               env: dict | None = None, results: list | None = None) -> int:
    """Run `work(task)` over tasks, in this process when one worker suffices, else in a pool of
    spawned processes (never forked: a parent that used OpenCV's or llvmpipe's threads would hand
    its children dead pools). `init(*initargs)` prepares each worker; `close()` tidies up the
    in-process one; `env` holds variables set (unless set already) while the pool starts; `results`,
    when given, receives what each `work(task)` returned. Returns the number of workers used."""
    workers = max(1, min(workers, len(tasks) or 1))
    if not tasks:
        return workers
    if workers == 1:
        init(*initargs)
        try:
            for t in tasks:
                r = work(t)
                if results is not None:
                    results.append(r)
                if bar is not None:
                    bar.update(size(t))
        finally:
            if close is not None:
                close()
        return workers
    with env_defaults(env), mp.get_context("spawn").Pool(workers, initializer=init, initargs=initargs) as pool:
        for t, r in zip(tasks, pool.imap(work, tasks)):
            if results is not None:
                results.append(r)
            if bar is not None:
                bar.update(size(t))
    return workers


@contextlib.contextmanager
def env_defaults(env: dict | None):
    """Set the variables of `env` that are not set already (for the processes started meanwhile);
    afterwards remove the ones this set."""
    added = [k for k in env or {} if k not in os.environ]
    for k in added:
        os.environ[k] = env[k]
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def clear_listed(out: Path, what: str) -> None:
    """`--force`: remove the files the folder's simloc manifest lists, and the sequence folders
    that are empty then. A folder without a simloc manifest is refused; files the manifest does not
    list (a user's notes, another tool's data) are kept, and so are the folders holding them."""
    if not (out / MANIFEST).is_file():
        raise SimlocError(f"--force: {out} has no manifest.json, so simloc did not write it; {what} replaces "
                          f"only folders it wrote (move its contents away, or choose another --out)")
    m = read_manifest(out)
    files, folders = manifest_files(out, m)
    for p in files:
        if p.name != MANIFEST:
            p.unlink(missing_ok=True)
    for d in folders:
        with contextlib.suppress(OSError):
            d.rmdir()  # only when empty
    (out / MANIFEST).unlink(missing_ok=True)


def _undo_unfinished(out: Path, manifest: dict) -> None:
    """Remove what a run wrote when it finished no frame, so the corrected rerun needs no --force."""
    files, folders = manifest_files(out, manifest)
    if any(p.name.endswith(".pose.txt") for p in files):
        return
    for p in files:
        p.unlink(missing_ok=True)
    for d in folders:
        with contextlib.suppress(OSError):
            d.rmdir()


class JobFolder:
    """The output folder of a job while it runs (see `open_output`)."""

    def __init__(self, out: Path, fresh: bool):
        self.out, self.fresh = out, fresh
        self.manifest: dict | None = None

    def begin(self, manifest: dict, sequences) -> None:
        """Write the manifest (complete: false) and create the sequence folders."""
        self.manifest = dict(manifest, complete=False)
        check_manifest(self.manifest, self.out / MANIFEST)
        for s in sequences:
            (self.out / sequence_dir_name(s)).mkdir(exist_ok=True)
        atomic_write_json(self.out / MANIFEST, self.manifest)

    def finish(self, **fields) -> dict:
        """Mark the manifest complete (or as `fields` say) once every chunk is written."""
        self.manifest.update({"complete": True, **fields})
        atomic_write_json(self.out / MANIFEST, self.manifest)
        return self.manifest


@contextlib.contextmanager
def open_output(out: Path, what: str, check: Callable[[Path, dict | None, bool], None],
                shared: bool = False) -> Iterator[JobFolder]:
    """Take `out` under an exclusive lock (shared with sibling shards when `shared`), let
    `check(out, manifest or None, empty)` accept what the folder holds (or raise, or clear it),
    and yield a JobFolder. A run that fails before finishing any frame in a folder it found empty
    removes what it wrote."""
    with acquire(out, what, shared=shared):
        entries = folder_entries(out)
        old = read_manifest(out) if (out / MANIFEST).is_file() else None
        check(out, old, not entries)
        if not os.access(out, os.W_OK | os.X_OK):
            raise SimlocError(f"output folder {out} is not writable")
        job = JobFolder(out, fresh=not folder_entries(out))
        try:
            yield job
        except BaseException:
            if job.fresh and job.manifest is not None and not shared:
                _undo_unfinished(out, job.manifest)
            raise
