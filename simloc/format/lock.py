"""An exclusive advisory lock on an output folder, so that two writers never mix their files.

`acquire(folder, what)` is a context manager: it creates the folder when needed, takes an
`fcntl.flock` lock on `folder/.simloc.lock` for as long as the `with` block runs, and refuses a
second writer with a `FolderLockedError` naming the process that holds the lock. Shards of one
job write disjoint files into one folder: `acquire(..., shared=True)` lets shard holders share
the folder while still excluding every exclusive writer (a shard then also locks its own shard
name, so one shard never runs twice).

The lock file is removed when the last holder leaves; a holder that finds, after locking, that
the path no longer names the file it locked (removed by a leaving holder in between) tries again,
so removal never lets two writers in. Linux and macOS only (fcntl).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import sys
from collections.abc import Iterator
from pathlib import Path

from simloc.errors import SimlocError

LOCK_NAME = ".simloc.lock"


class FolderLockedError(SimlocError):
    """Another process writes the folder."""


def _holder(path: Path) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        text = ""
    return text or "another process"


def _lock_file(path: Path, mode: int, what: str, wait: bool = False) -> int:
    """Open and flock `path`, retrying when the file was removed under us. Returns the fd."""
    for _ in range(100):
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, mode if wait else mode | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise FolderLockedError(
                    f"{path.parent}: is being written by {_holder(path)}; {what} refuses to write into it at the "
                    f"same time (wait for that process to finish, or choose another output folder)") from None
            raise
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)
    raise FolderLockedError(f"{path}: could not take the lock (the file keeps being replaced)")


def _release(path: Path, fd: int) -> None:
    """Remove the lock file when no other holder shares it, then unlock."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # succeeds only for the last holder
        path.unlink(missing_ok=True)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def acquire(folder: str | os.PathLike, what: str, shared: bool = False, name: str = LOCK_NAME,
            wait: bool = False) -> Iterator[Path]:
    """Hold the write lock of `folder` (created, with its parents, when missing) for a `with` block.

    what: the command that writes, for the messages ("simloc render"). shared: a shard of a job
    that may share the folder with its sibling shards, never with an exclusive writer. name: the
    lock file (another name locks another thing in the folder). wait: block until the lock is
    free instead of refusing (for short critical sections). When the
    block ends and the folder was created here and holds nothing else, the folder is removed, so a
    run that failed before writing anything leaves the file system as it found it.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise SimlocError(f"{folder}: exists and is not a folder; {what} needs an output folder")
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SimlocError(f"{folder}: cannot create the output folder ({e.strerror or e}); {what} needs a "
                          f"writable output folder") from None
    path = folder / name
    try:
        fd = _lock_file(path, fcntl.LOCK_SH if shared else fcntl.LOCK_EX, what, wait)
    except OSError as e:  # a read-only folder: name it, not the lock file in it
        _undo_created(folder, created)
        if e.errno not in (errno.EROFS, errno.EACCES, errno.EPERM):
            raise
        raise SimlocError(f"{folder}: not writable ({e.strerror or e}); {what} needs a writable output "
                          f"folder") from None
    except BaseException:
        _undo_created(folder, created)
        raise
    try:
        if not shared:
            os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} ({what}: {' '.join(sys.argv[1:])[:200]})\n".encode(), 0)
        yield path
    finally:
        _release(path, fd)
        if created:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only when empty


def _undo_created(folder: Path, created: bool) -> None:
    if created:
        with contextlib.suppress(OSError):
            folder.rmdir()


def lock_files(folder: str | os.PathLike) -> set[str]:
    """Names of lock files in `folder` (ignored when deciding whether a folder is empty)."""
    return {p.name for p in Path(folder).glob(".simloc*.lock")}
