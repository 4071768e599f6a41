"""Progress of long commands: a tqdm bar on a terminal, plain log lines anywhere else.

A bar redraws itself with carriage returns, which a terminal shows in place but a log file
(CI, `> log 2>&1`, a cluster job) keeps as hundreds of updates glued into one line. So when
the stream is not a terminal, `progress()` prints one plain line each time the work passes
another `step` (10 %) of its total, and at least every `every_s` (30 s) seconds while it
moves, then one closing line:

    render room: 800/2000 frames (40 %), 41.2 frames/s, 19 s elapsed, about 29 s left

Every command of both packages (render, degrade, reconstruct, train, eval, predict, study,
demo) shows its progress through this module, so they all behave alike. It sits beside the
other output mechanics (atomic writes, locks) in the layer that fusionloc may import.
`SIMLOC_PROGRESS=bar|lines|off` overrides the choice (`auto`, the default, picks by
`isatty()`); a command's `--no-progress` turns both off.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Iterable

from tqdm import tqdm

from simloc.errors import ParameterError

MODE_ENV = "SIMLOC_PROGRESS"
MODES = ("auto", "bar", "lines", "off")
STEP = 0.10  # a line each time another tenth of the total is done
EVERY_S = 30.0  # and at least this often while the work moves
MIN_GAP_S = 2.0  # but step lines no closer together than this (short loops print little)


def progress_mode(stream=None) -> str:
    """"bar", "lines" or "off": what `progress()` shows on `stream` (default: sys.stderr)."""
    mode = os.environ.get(MODE_ENV, "auto").strip().lower() or "auto"
    if mode not in MODES:
        raise ParameterError(f"{MODE_ENV}={mode!r}: expected one of {', '.join(MODES)}")
    if mode != "auto":
        return mode
    stream = sys.stderr if stream is None else stream
    try:
        return "bar" if stream.isatty() else "lines"
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return "lines"


def progress(iterable: Iterable | None = None, *, total: float | None = None, desc: str = "", unit: str = "it",
             initial: float = 0, leave: bool = True, disable: bool = False, stream=None):
    """A progress reporter with tqdm's small interface: iterate over it, or call `update(n)`;
    `set_postfix(...)`, `close()`, and use as a context manager.

    total: the amount of work (default: len(iterable) where it has one). leave=False: no
    closing line (for inner loops whose caller prints its own summary, as training epochs do).
    disable: show nothing (a command's --no-progress)."""
    if total is None and iterable is not None:
        try:
            total = len(iterable)
        except TypeError:
            total = None
    mode = "off" if disable else progress_mode(stream)
    if mode == "bar":
        return tqdm(iterable, total=total, desc=desc, unit=unit, initial=initial, leave=leave,
                    dynamic_ncols=True, file=stream)
    return LineProgress(iterable, total=total, desc=desc, unit=unit, initial=initial, leave=leave,
                        stream=stream, silent=mode == "off")


def write(message: str) -> None:
    """Print a message line (to stdout) without breaking a bar drawn on the terminal."""
    tqdm.write(message)


def _duration(s: float) -> str:
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


class LineProgress:
    """Plain-line progress (see the module docstring); `clock` is injectable for tests."""

    def __init__(self, iterable: Iterable | None = None, *, total: float | None = None, desc: str = "",
                 unit: str = "it", initial: float = 0, leave: bool = True, stream=None, silent: bool = False,
                 step: float = STEP, every_s: float = EVERY_S, min_gap_s: float = MIN_GAP_S,
                 clock: Callable[[], float] = time.monotonic):
        self.iterable, self.total, self.desc, self.unit = iterable, total, desc, unit
        self.n = self.initial = initial
        self.leave, self._stream, self.silent = leave, stream, silent
        self.step, self.every_s, self.min_gap_s, self._clock = step, every_s, min_gap_s, clock
        self.postfix = ""
        self.lines = 0
        self._t0 = self._last = clock()
        self._next_step = self._step_after(initial)
        self._closed = False

    # ---- tqdm's interface ------------------------------------------------------------
    def __iter__(self):
        try:
            for item in self.iterable:
                yield item
                self.update(1)
        finally:
            self.close()

    def __len__(self) -> int:
        return int(self.total or 0)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kwargs) -> None:
        items = dict(ordered_dict or {}, **kwargs)
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def update(self, n: float = 1) -> None:
        self.n += n
        if self.silent or self._closed:
            return
        now = self._clock()
        # the step that completes the work is left to the closing line
        stepped = self.total and self._next_step * self.total - 1e-9 <= self.n < self.total
        if (stepped and now - self._last >= self.min_gap_s) or now - self._last >= self.every_s:
            self._emit(now)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if not self.silent and self.leave:
            self._emit(self._clock(), final=True)

    # ---- lines -----------------------------------------------------------------------
    def _step_after(self, n: float) -> float:
        """The next fraction of the total, in steps, that is above n."""
        if not self.total:
            return math.inf
        return (math.floor(n / self.total / self.step + 1e-9) + 1) * self.step

    def line(self, now: float, final: bool = False) -> str:
        elapsed = now - self._t0
        done = self.n - self.initial
        rate = done / elapsed if elapsed > 0 else 0.0
        head = f"{self.desc}: " if self.desc else ""
        if self.total:
            text = f"{head}{self.n:g}/{self.total:g} {self.unit}s ({100 * self.n / self.total:.0f} %)"
        else:
            text = f"{head}{self.n:g} {self.unit}s"
        text += f", {rate:.3g} {self.unit}s/s, {_duration(elapsed)} elapsed"
        if final:
            text += ", done" if not self.total or self.n >= self.total else ", stopped"
        elif self.total and rate > 0 and self.n < self.total:
            text += f", about {_duration((self.total - self.n) / rate)} left"
        return text + (f" ({self.postfix})" if self.postfix else "")

    def _emit(self, now: float, final: bool = False) -> None:
        stream = sys.stderr if self._stream is None else self._stream
        stream.write(self.line(now, final) + "\n")
        stream.flush()
        self.lines += 1
        self._last = now
        self._next_step = self._step_after(self.n)
