"""simloc.format.png writes PNGs that libpng (OpenCV) and Pillow decode to the exact input."""

import io
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image

from simloc.format import DEPTH_INVALID, decode_depth_mm, encode_depth_mm, encode_png, png


def _images():
    rng = np.random.default_rng(7)
    depth = rng.uniform(0.5, 4.0, (48, 64)).astype(np.float32)
    depth[::5, ::3] = 0.0
    return {
        "uint16 depth": encode_depth_mm(depth),
        "uint16 extremes": np.array([[0, 1, 255, 256], [65534, 65535, 32768, 4660]], np.uint16),
        "uint8 grey": rng.integers(0, 256, (13, 7), dtype=np.uint8),
        "uint8 rgb": rng.integers(0, 256, (9, 11, 3), dtype=np.uint8),
        "one pixel": np.full((1, 1), 4660, np.uint16),
        "strided view": rng.integers(0, 65536, (20, 30), dtype=np.uint16)[::2, ::3],
        "BGR-flipped view": rng.integers(0, 256, (8, 6, 3), dtype=np.uint8)[..., ::-1],
    }


@pytest.mark.parametrize("name", list(_images()))
def test_opencv_and_pillow_decode_the_exact_image(name):
    img = _images()[name]
    data = png.encode(img)
    by_cv = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img.ndim == 3:
        by_cv = by_cv[..., ::-1]  # OpenCV hands colour back as BGR
    by_pil = np.asarray(Image.open(io.BytesIO(data)))
    assert by_cv.dtype == img.dtype and by_pil.dtype == img.dtype
    np.testing.assert_array_equal(by_cv, img)
    np.testing.assert_array_equal(by_pil, img)


def test_chunks_are_well_formed():
    data = png.encode(_images()["uint8 rgb"])
    assert data[:8] == png.SIGNATURE
    pos, kinds = 8, []
    while pos < len(data):
        (n,) = np.frombuffer(data[pos:pos + 4], ">u4")
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        (crc,) = np.frombuffer(data[pos + 8 + n:pos + 12 + n], ">u4")
        assert crc == zlib.crc32(kind + body), kind
        kinds.append(kind)
        pos += 12 + n
    assert kinds == [b"IHDR", b"IDAT", b"IEND"] and pos == len(data)


def test_depth_round_trip_through_the_dataset_encoding():
    rng = np.random.default_rng(3)
    depth = np.round(rng.uniform(0.4, 8.0, (30, 40)), 3).astype(np.float32)
    depth[0, :5] = 0.0
    raw = cv2.imdecode(np.frombuffer(encode_png(encode_depth_mm(depth), rgb=False), np.uint8), cv2.IMREAD_UNCHANGED)
    assert (raw[0, :5] == DEPTH_INVALID).all()
    np.testing.assert_allclose(decode_depth_mm(raw), depth, atol=5e-4)


@pytest.mark.parametrize("bad", [np.zeros((4, 4), np.float32), np.zeros((4, 4, 4), np.uint8),
                                 np.zeros((4, 4, 3), np.uint16), np.zeros((0, 4), np.uint8), np.zeros(5, np.uint8)])
def test_unsupported_images_are_refused(bad):
    with pytest.raises(ValueError, match="expected HxW uint8/uint16 or HxWx3 uint8"):
        png.encode(bad)


def test_rgb_flag_must_match_the_image():
    with pytest.raises(ValueError, match="rgb=True"):
        encode_png(np.zeros((4, 4), np.uint8), rgb=True)
