"""A float32 array saved as a PyTorch tensor file (what `torch.load` reads), written without torch.

ACE and DSAC* read their scene-coordinate targets (`init/*.dat`) with `torch.load`; simloc never
imports torch, so the file is written here: PyTorch's zip layout (`<name>/data.pkl`, a pickle
that rebuilds the tensor with `torch._utils._rebuild_tensor_v2` from a persistent storage id,
`<name>/data/0` with the raw little-endian floats, `<name>/byteorder`, `<name>/version`), all
stored uncompressed. `torch.load(path, weights_only=True)` accepts it (tests/simloc/test_export.py).
"""

from __future__ import annotations

import io
import os
import struct
import zipfile

import numpy as np

from simloc.format.atomic import atomic_write_bytes


def _str(s: str) -> bytes:
    b = s.encode("utf-8")
    return b"X" + struct.pack("<I", len(b)) + b


def _int(v: int) -> bytes:
    return b"J" + struct.pack("<i", int(v))


def _tuple(items: list[bytes]) -> bytes:
    return b"(" + b"".join(items) + b"t"


def _tensor_pickle(shape: tuple[int, ...], numel: int) -> bytes:
    """Pickle (protocol 2) of a contiguous float32 CPU tensor whose storage is persistent id '0'."""
    strides, acc = [], 1
    for n in reversed(shape):
        strides.insert(0, acc)
        acc *= n
    storage = _tuple([_str("storage"), b"ctorch\nFloatStorage\n", _str("0"), _str("cpu"), _int(numel)]) + b"Q"
    args = _tuple([storage, _int(0), _tuple([_int(n) for n in shape]), _tuple([_int(s) for s in strides]),
                   b"\x89", b"ccollections\nOrderedDict\n)R"])
    return b"\x80\x02ctorch._utils\n_rebuild_tensor_v2\n" + args + b"R."


def tensor_file_bytes(array: np.ndarray, name: str = "archive") -> bytes:
    """The bytes of a PyTorch tensor file holding `array` as a float32 tensor of the same shape."""
    a = np.ascontiguousarray(array, dtype="<f4")
    buf = io.BytesIO()
    entries = {"data.pkl": _tensor_pickle(a.shape, a.size), "byteorder": b"little", "data/0": a.tobytes(),
               "version": b"3\n"}
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as z:
        for entry, data in entries.items():  # a fixed date: the same array gives the same bytes
            z.writestr(zipfile.ZipInfo(f"{name}/{entry}", date_time=(1980, 1, 1, 0, 0, 0)), data)
    return buf.getvalue()


def write_tensor_file(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write `array` (any shape) as a float32 PyTorch tensor file, atomically."""
    atomic_write_bytes(path, tensor_file_bytes(array))
