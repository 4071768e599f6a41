"""PNG encoding for the dataset writers: libpng's format, libdeflate's deflate.

Every frame simloc writes is three or four PNGs, and at 640x480 zlib's deflate (the one OpenCV's
libpng calls) costs about 4 ms of a 16-bit depth map even at level 1: it was the largest single
cost of `simloc degrade`. libdeflate (the `deflate` package) writes the same zlib stream format
about 1.6x faster than zlib at level 1 and 6-14 % smaller, but libpng cannot be told to use it,
so this module writes the four chunks a PNG needs (signature, IHDR, one IDAT, IEND) itself. Rows
use the SUB filter, as the OpenCV writer did before. Reading stays with OpenCV (any PNG a user
brings must decode).

The bytes are a function of the pixels (and of DEFLATE_LEVEL and libdeflate's version): libdeflate
compresses a whole buffer per call from freshly initialised match-finder tables, with no streaming
state, no threads and no CPU-dependent choice of matches. Intel ISA-L, the encoder before it (2.4x
faster than libdeflate), gave two different streams for the same rows about once in a few thousand
frames (tests/data/png-two-streams), which broke byte-identical resumes and shards (issue 22 §1).
tests/simloc/test_reproducible_bytes.py encodes the same frames in processes with garbage-filled,
debug and multi-threaded allocators and, when qemu-user is there, on emulated CPUs without
AVX-512/AVX2/AVX, and compares every hash.
"""

from __future__ import annotations

import struct
import zlib

import deflate
import numpy as np

SIGNATURE = b"\x89PNG\r\n\x1a\n"
# libdeflate level 1: its fastest level that searches for matches (level 0 stores the rows
# uncompressed, files 5-10x larger for depth)
DEFLATE_LEVEL = 1

# (dtype, channels) -> (bit depth, PNG colour type)
_FORMATS = {
    (np.dtype(np.uint8), 1): (8, 0),
    (np.dtype(np.uint16), 1): (16, 0),
    (np.dtype(np.uint8), 3): (8, 2),
}


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def sub_filtered_rows(image: np.ndarray) -> np.ndarray:
    """The image's scanlines as PNG stores them before deflate: a filter byte (1 = SUB) and the
    row's bytes, each minus the byte one pixel to its left (mod 256). 16-bit samples are big-endian."""
    h = image.shape[0]
    if image.dtype == np.uint16:
        image = image.astype(">u2")
    row = np.ascontiguousarray(image).view(np.uint8).reshape(h, -1)
    bpp = image.itemsize * (image.shape[2] if image.ndim == 3 else 1)
    out = np.empty((h, row.shape[1] + 1), np.uint8)
    out[:, 0] = 1
    out[:, 1:1 + bpp] = row[:, :bpp]
    np.subtract(row[:, bpp:], row[:, :-bpp], out=out[:, 1 + bpp:])
    return out


def encode(image: np.ndarray) -> bytes:
    """PNG bytes of an HxW uint8 or uint16 greyscale image, or an HxWx3 uint8 image whose
    channels are R, G, B in that order (PNG's own order; no BGR swap as with OpenCV)."""
    image = np.asarray(image)
    channels = image.shape[2] if image.ndim == 3 else 1
    fmt = _FORMATS.get((image.dtype, channels)) if image.ndim in (2, 3) else None
    if fmt is None or image.size == 0:
        raise ValueError(
            f"cannot write a {image.shape} {image.dtype} image as PNG: "
            "expected HxW uint8/uint16 or HxWx3 uint8, non-empty"
        )
    h, w = image.shape[:2]
    bit_depth, colour_type = fmt
    header = struct.pack(">IIBBBBB", w, h, bit_depth, colour_type, 0, 0, 0)
    data = deflate.zlib_compress(sub_filtered_rows(image).tobytes(), DEFLATE_LEVEL)
    return SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", data) + _chunk(b"IEND", b"")
