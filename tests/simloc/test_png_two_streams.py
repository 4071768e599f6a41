"""The one recorded case of the PNG writer giving two byte streams for one image (issue 22 §1):
tests/data/png-two-streams/README.md. It pins the difference to the deflate step, not the
renderer: the pixels and the filtered rows are the same, and both streams are valid zlib. The
writer has used libdeflate since; tests/simloc/test_reproducible_bytes.py encodes this image too,
in processes of their own, and needs one stream from all of them."""

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from simloc.format import png

HERE = Path(__file__).resolve().parents[1] / "data" / "png-two-streams"


def idat(data: bytes) -> bytes:
    i, out = 8, b""
    while i < len(data):
        (n,) = struct.unpack(">I", data[i:i + 4])
        if data[i + 4:i + 8] == b"IDAT":
            out += data[i + 8:i + 8 + n]
        i += 12 + n
    return out


def recorded_pixels() -> np.ndarray:
    return cv2.imread(str(HERE / "first-render.depth.png"), cv2.IMREAD_UNCHANGED)


def test_the_two_recorded_streams_hold_the_same_pixels_and_the_writer_now_gives_one():
    first, resumed = ((HERE / f"{k}-render.depth.png").read_bytes() for k in ("first", "resumed"))
    a, b = (cv2.imdecode(np.frombuffer(x, np.uint8), cv2.IMREAD_UNCHANGED) for x in (first, resumed))
    np.testing.assert_array_equal(a, b)
    rows = png.sub_filtered_rows(a).tobytes()
    assert zlib.decompress(idat(first)) == rows == zlib.decompress(idat(resumed))
    assert first != resumed and first[:8 + 25] == resumed[:8 + 25]  # the same signature and IHDR
    now = {png.encode(a.copy()) for _ in range(20)}
    assert len(now) == 1
    (written,) = now
    assert written not in (first, resumed) and zlib.decompress(idat(written)) == rows  # libdeflate's own stream
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(written, np.uint8), cv2.IMREAD_UNCHANGED), a)
