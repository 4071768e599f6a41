"""Atomic file writes: data goes to a temporary name in the same folder, then `os.replace`,
so a file either does not exist or is complete.

The files get the mode an ordinary `open()` would give them under the process's umask (0644
with the usual umask 022), not the 0600 of `tempfile.mkstemp`. A failed write (a full disk)
raises an OSError that names the file.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

_UMASK: int | None = None


def _umask() -> int:
    """The process umask, read once (from /proc where there is one, so as not to change it)."""
    global _UMASK
    if _UMASK is None:
        try:
            for line in Path("/proc/self/status").read_text().splitlines():
                if line.startswith("Umask:"):
                    _UMASK = int(line.split()[1], 8)
        except (OSError, ValueError):
            pass
        if _UMASK is None:
            _UMASK = os.umask(0o022)
            os.umask(_UMASK)
    return _UMASK


def file_mode() -> int:
    """Permission bits of a new file as `open(path, "w")` would create it."""
    return 0o666 & ~_umask()


def temporary_path(path: Path) -> tuple[int, str]:
    """(fd, name) of a new temporary file beside `path`, with the mode of an ordinary new file."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.fchmod(fd, file_mode())
    return fd, tmp


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` so that `path` either does not exist or is complete."""
    path = Path(path)
    fd, tmp = temporary_path(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(e, OSError) and not e.filename and e.errno:
            raise OSError(e.errno, f"{e.strerror or e} while writing", str(path)) from None
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def link_or_copy(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Make `dst` a hard link to `src` (a copy, with an ordinary new file's mode, where linking fails),
    replacing `dst` atomically: it is never missing or partial, and a later atomic replace of `src`
    leaves it holding the old file."""
    dst = Path(dst)
    fd, tmp = temporary_path(dst)
    os.close(fd)
    try:
        os.unlink(tmp)
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
