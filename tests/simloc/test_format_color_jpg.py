"""`.color.jpg` colour files (what some 7-Scenes copies and converted datasets carry): found by the
layout beside the pose file, read as RGB (not OpenCV's BGR), and refused with the file's name when
they do not decode."""

import cv2
import numpy as np
import pytest

from simloc.format import DatasetFormatError, list_sequence_frames, read_color, write_depth_png, write_pose


def _frame(seq_dir, i, rgb, suffix):
    write_pose(seq_dir / f"frame-{i:06d}.pose.txt", np.eye(4))
    write_depth_png(seq_dir / f"frame-{i:06d}.depth.png", np.full(rgb.shape[:2], 1.5, np.float32))
    path = seq_dir / f"frame-{i:06d}.color{suffix}"
    assert cv2.imwrite(str(path), rgb[..., ::-1].copy())  # OpenCV writes BGR
    return path


def test_jpg_colour_is_found_and_read_as_rgb(tmp_path):
    d = tmp_path / "seq-01"
    d.mkdir()
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :32] = (220, 30, 20)  # red left half
    rgb[:, 32:] = (20, 40, 230)  # blue right half
    jpg = _frame(d, 0, rgb, ".jpg")
    png = _frame(d, 1, rgb, ".png")
    refs = list_sequence_frames(d, 1)
    assert [r.color_path for r in refs] == [jpg, png]
    got_jpg, got_png = read_color(refs[0].color_path), read_color(refs[1].color_path)
    assert got_jpg.shape == (48, 64, 3) and got_jpg.dtype == np.uint8
    np.testing.assert_array_equal(got_png, rgb)  # lossless
    # JPEG is lossy: away from the colour boundary within a few levels, and the channels in RGB order
    assert np.abs(got_jpg[4:-4, 4:24].astype(int) - rgb[4:-4, 4:24]).max() <= 12
    assert got_jpg[24, 8, 0] > 180 and got_jpg[24, 8, 2] < 60
    assert got_jpg[24, 56, 2] > 180 and got_jpg[24, 56, 0] < 60


def test_a_png_and_a_jpg_of_one_frame_prefer_the_png(tmp_path):
    d = tmp_path / "seq-01"
    d.mkdir()
    rgb = np.full((16, 16, 3), 100, np.uint8)
    png = _frame(d, 0, rgb, ".png")
    cv2.imwrite(str(d / "frame-000000.color.jpg"), rgb)
    assert list_sequence_frames(d, 1)[0].color_path == png


def test_a_corrupt_jpg_names_the_file(tmp_path):
    bad = tmp_path / "frame-000000.color.jpg"
    bad.write_bytes(b"\xff\xd8\xff not really a jpeg")
    with pytest.raises(DatasetFormatError, match="frame-000000.color.jpg: cannot decode"):
        read_color(bad)
