"""The shape of a JSON file checked against what its reader expects, with one message that names
the file and the field: `manifest.json: field 'frames_per_sequence': expected an object, got 600`.

A shape is written with plain Python values:

- a type or a tuple of types: `int`, `float` (any finite number, bools excluded), `str`, `bool`,
  `list`, `dict`, `None` (JSON null);
- `{"key": shape, "other?": shape}`: an object with those keys (a trailing `?` makes one
  optional; other keys are allowed);
- `[shape]`: a list whose items all have that shape;
- `MapOf(shape)`: an object with any keys whose values all have that shape;
- `AnyOf(shape, shape, ...)`: one of the shapes.

`read_json(path, shape)` reads, parses and checks a file; `check_shape(obj, shape, file)`
checks an object already read. Both raise `DatasetFormatError`. fusionloc uses them for its
metrics.json.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from simloc.format.errors import DatasetFormatError


@dataclass(frozen=True)
class MapOf:
    value: object


@dataclass(frozen=True)
class AnyOf:
    options: tuple

    def __init__(self, *options):
        object.__setattr__(self, "options", options)


_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true or false", list: "a list",
          dict: "an object", None: "null", type(None): "null"}


def _describe(shape) -> str:
    if isinstance(shape, tuple):
        return " or ".join(_describe(s) for s in shape)
    if isinstance(shape, AnyOf):
        return " or ".join(_describe(s) for s in shape.options)
    if isinstance(shape, (dict, MapOf)):
        return "an object"
    if isinstance(shape, list):
        return f"a list of {_describe(shape[0]).removeprefix('an ').removeprefix('a ')}s" if shape else "a list"
    return _NAMES.get(shape, str(shape))


def _short(value) -> str:
    text = json.dumps(value) if not isinstance(value, float) or math.isfinite(value) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _matches_type(value, t) -> bool:
    if t is None or t is type(None):
        return value is None
    if t is bool:
        return isinstance(value, bool)
    if t is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if t is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    return isinstance(value, t)


def _first_error(value, shape, where: str) -> tuple[str, str] | None:  # noqa: C901 (one branch per kind of shape)
    """(field path, message) of the first mismatch, or None."""
    if isinstance(shape, AnyOf):
        errors = [_first_error(value, s, where) for s in shape.options]
        if any(e is None for e in errors):
            return None
        deepest = [e for e in errors if e[0] != where]
        return deepest[0] if len(deepest) == 1 else (where, f"expected {_describe(shape)}, got {_short(value)}")
    if isinstance(shape, tuple):
        return None if any(_first_error(value, s, where) is None for s in shape) else \
            (where, f"expected {_describe(shape)}, got {_short(value)}")
    if isinstance(shape, dict):
        if not isinstance(value, dict):
            return where, f"expected an object, got {_short(value)}"
        for key, sub in shape.items():
            optional = key.endswith("?")
            key = key.rstrip("?")
            field = f"{where}.{key}" if where else key
            if key not in value:
                if optional:
                    continue
                return field, f"missing (expected {_describe(sub)})"
            err = _first_error(value[key], sub, field)
            if err:
                return err
        return None
    if isinstance(shape, MapOf):
        if not isinstance(value, dict):
            return where, f"expected an object, got {_short(value)}"
        for key, v in value.items():
            err = _first_error(v, shape.value, f"{where}.{key}" if where else str(key))
            if err:
                return err
        return None
    if isinstance(shape, list):
        if not isinstance(value, list):
            return where, f"expected {_describe(shape)}, got {_short(value)}"
        for i, v in enumerate(value):
            err = _first_error(v, shape[0], f"{where}[{i}]")
            if err:
                return err
        return None
    if not _matches_type(value, shape):
        return where, f"expected {_describe(shape)}, got {_short(value)}"
    return None


def check_shape(obj, shape, file: str | os.PathLike) -> None:
    """Raise DatasetFormatError naming `file` and the first field of `obj` that does not fit `shape`."""
    err = _first_error(obj, shape, "")
    if err is not None:
        field, message = err
        raise DatasetFormatError(f"{file}: {'field ' + repr(field) if field else 'top level'}: {message}")


def read_json(path: str | os.PathLike, shape, what: str = "") -> object:
    """Read a JSON file and check its shape. what: a hint for a missing file ("a simloc dataset")."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetFormatError(f"{path}: not found" + (f"; expected {what}" if what else "")) from None
    except IsADirectoryError:
        raise DatasetFormatError(f"{path}: is a folder, expected a JSON file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetFormatError(f"{path}: cannot read ({e})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise DatasetFormatError(f"{path}: not valid JSON ({e})") from None
    check_shape(obj, shape, path)
    return obj
