"""Typed, range-checked command-line values: every numeric option of simloc is read through one of
these, so a bad value ends at parse time in one line that names the flag, the value and the
allowed range (`argument --frames: expected an integer in 1..10000000, got '1e20'`).
"""

from __future__ import annotations

import argparse
import math

from simloc.errors import ParameterError

MAX_SEED = 2**63 - 1


def _fmt(x) -> str:
    return "inf" if x == math.inf else f"{x:g}" if isinstance(x, float) else str(x)


def integer(lo: int, hi: int | None = None, what: str = "an integer"):
    """argparse type: an integer in lo..hi (hi None = no upper bound)."""
    span = f"{what} >= {lo}" if hi is None else f"{what} in {lo}..{hi}"

    def parse(text: str) -> int:
        try:
            v = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {span}, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"expected {span}, got {v}")
        return v

    parse.__name__ = "integer"
    return parse


def number(lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False, hi_open: bool = False):
    """argparse type: a finite number in [lo, hi] (open ends with lo_open / hi_open)."""
    left, right = "(" if lo_open else "[", ")" if hi_open else "]"
    span = "a finite number" if lo == -math.inf and hi == math.inf else \
        f"a number in {left}{_fmt(lo)}, {_fmt(hi)}{right}"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {span}, got {text!r}") from None
        bad = (not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo) or (hi_open and v == hi))
        if bad:
            raise argparse.ArgumentTypeError(f"expected {span}, got {text!r}")
        return v

    parse.__name__ = "number"
    return parse


SEED = integer(0, MAX_SEED, "a seed (an integer)")
WORKERS = integer(0, 256)
SIDE = integer(16, 8192)  # image side, px: below, the sensor models have no room; above, no GL buffer


def check_sensor_params(name: str, params: dict, flag: str = "--sensor-param") -> None:
    """Each given sensor parameter has the type of the model's own default (a number where the
    default is a number, true/false where it is a bool), and the model accepts them all; else a
    ParameterError naming the flag and the values."""
    from simloc.errors import SimlocError
    from simloc.sensors import get_sensor

    try:
        defaults = get_sensor(name).params()
    except SimlocError:  # a model with required parameters, or an unknown name (reported below)
        defaults = {}
    for key, value in params.items():
        d = defaults.get(key)
        if isinstance(d, bool):
            ok, want = isinstance(value, bool), "true or false"
        elif isinstance(d, (int, float)):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            want = "a finite number"
        else:
            continue
        if not ok:
            raise ParameterError(f"{flag} {key}={value}: expected {want} (the {name} default is {d!r})")
    try:
        get_sensor(name, **params)
    except (ValueError, TypeError) as e:
        if isinstance(e, SimlocError):
            raise
        given = " ".join(f"{k}={v}" for k, v in params.items())
        raise ParameterError(f"{flag} {given}: the {name} sensor model rejects it ({e})") from None
