"""fusionloc.data.reader: the 7-Scenes reader on real files and on every malformed input."""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import numpy as np
import pytest

from fusionloc.data.reader import SevenScenesReader
from fusionloc.data.testing import write_box_dataset
from simloc.format import DatasetFormatError, find_scenes, split_sequences
from tests.conftest import realdata, write_bundlefusion_like_frames, write_vreloc_like_frame

QUIRKY = {"vreloc-realsense": write_vreloc_like_frame, "bundlefusion-structure": write_bundlefusion_like_frames}


def _scene_from_frames(tmp_path: Path, frames: Path, crlf_split: bool = True) -> Path:
    """A one-sequence 7-Scenes scene around a folder of frames (linked, not copied)."""
    root = tmp_path / ("scene-" + frames.name)
    seq = root / "seq-01"
    seq.mkdir(parents=True)
    for f in sorted(frames.glob("frame-*")):
        os.symlink(f, seq / f.name)
    nl = "\r\n" if crlf_split else "\n"
    (root / "TrainSplit.txt").write_bytes(f"sequence1{nl}".encode())
    (root / "TestSplit.txt").write_bytes(f"sequence1{nl}".encode())
    return root


def _check_reader(root: Path, n: int) -> SevenScenesReader:
    r = SevenScenesReader(root, "train")
    assert len(r) == n
    f = r.read(n - 1)
    assert f.color.shape == (480, 640, 3) and f.color.dtype == np.uint8
    assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
    valid = f.depth > 0
    assert 0.2 < valid.mean() < 1.0
    assert 0.1 < np.median(f.depth[valid]) < 8.0  # metres, not millimetres
    np.testing.assert_allclose(f.T_world_cam[:3, :3] @ f.T_world_cam[:3, :3].T, np.eye(3), atol=1e-4)
    # no camera.json -> the 7-Scenes defaults
    assert r.rig.depth.fx == 585.0 and r.rig.color.fx == 525.0 and not r.rig.registered
    return r


@pytest.mark.parametrize("folder,n", [("vreloc-realsense", 1), ("bundlefusion-structure", 2)])
def test_reader_on_files_with_the_quirks_of_other_datasets(tmp_path, folder, n):
    """vReLoc (comma-separated poses, PNG colour) and BundleFusion (space-separated CRLF poses
    without a final newline, JPEG colour, 3-digit exponents), generated with those quirks."""
    written = QUIRKY[folder](tmp_path / folder, seed=1)
    r = _check_reader(_scene_from_frames(tmp_path, tmp_path / folder), n)
    np.testing.assert_array_equal(r.poses, np.asarray(written).reshape(n, 4, 4))  # every digit kept


@pytest.mark.parametrize("folder,n", [("vreloc-realsense", 1), ("bundlefusion-structure", 2)])
def test_reader_on_real_files(tmp_path, folder, n):
    """The same on the real files (opt-in: SIMLOC_REALDATA=DIR)."""
    _check_reader(_scene_from_frames(tmp_path, realdata(folder)), n)


def test_vreloc_comma_pose_values(tmp_path):
    r = SevenScenesReader(_scene_from_frames(tmp_path, realdata("vreloc-realsense")), "train")
    assert r.poses[0][0, 0] == pytest.approx(0.8292301536122672)
    assert r.poses[0][0, 1] == pytest.approx(-0.5587452442731206)


def test_quirky_files_match_clean_files(tmp_path):
    clean = SevenScenesReader(write_box_dataset(tmp_path / "a", frames=4, seed=3), "test")
    quirky = SevenScenesReader(write_box_dataset(tmp_path / "b", frames=4, seed=3, quirks=True),
                               "test")
    assert quirky.sequences == clean.sequences == [3]
    np.testing.assert_allclose(quirky.poses, clean.poses, atol=1e-6)  # 3-digit exponents, CRLF
    text = quirky.frames[0].pose_path.read_bytes()
    assert b"\t\r\n" in text and (b"e-00" in text or b"e+00" in text)
    fq, fc = quirky.read(0), clean.read(0)
    assert (fq.depth[:, -2:] == 0).all() and fq.depth[0, :3].tolist() == [0, 0, 0]  # 0 and 65535
    np.testing.assert_allclose(fq.depth[1:, :-2], fc.depth[1:, :-2], atol=1e-3)


@pytest.fixture()
def scene(tmp_path):
    return write_box_dataset(tmp_path / "s", train_sequences=1, test_sequences=1, frames=3)


def _expect(root, match, split="train", **kw):
    with pytest.raises(DatasetFormatError, match=match):
        r = SevenScenesReader(root, split, **kw)
        for i in range(len(r)):
            r.read(i)


def test_missing_split(scene):
    (scene / "TestSplit.txt").unlink()
    _expect(scene, "TestSplit.txt: split file not found.*no 'test' split", split="test")


def test_bad_split_line(scene):
    (scene / "TrainSplit.txt").write_text("sequence1\nseq two\n")
    _expect(scene, r"TrainSplit.txt:2: expected 'sequenceN'")


def test_missing_sequence_folder(scene):
    (scene / "TrainSplit.txt").write_text("sequence7\n")
    _expect(scene, "seq-07: sequence folder not found")


def test_gap_in_frames(scene):
    (scene / "seq-01" / "frame-000001.pose.txt").unlink()
    _expect(scene, "frame-000001.pose.txt: pose file not found")


def test_missing_depth_and_colour(scene):
    (scene / "seq-01" / "frame-000002.depth.png").unlink()
    _expect(scene, "frame-000002.depth.png: depth image not found")
    (scene / "seq-02" / "frame-000000.color.png").unlink()
    _expect(scene, "frame-000000.color.png: colour image not found", split="test")


@pytest.mark.parametrize("text,match", [
    ("1 2 3\n", "expected 16 numbers"),
    ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 x\n", "malformed pose"),
    ("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "rigid|rotation|orthonormal"),
])
def test_malformed_pose(scene, text, match):
    p = scene / "seq-01" / "frame-000001.pose.txt"
    p.write_text(text)
    with pytest.raises(DatasetFormatError, match="frame-000001.pose.txt") as e:
        SevenScenesReader(scene, "train")
    assert re.search(match, str(e.value), flags=re.IGNORECASE)


def test_corrupt_images(scene):
    (scene / "seq-01" / "frame-000001.depth.png").write_bytes(b"not a png")
    _expect(scene, "frame-000001.depth.png: cannot decode")
    import cv2

    cv2.imwrite(str(scene / "seq-01" / "frame-000001.depth.png"), np.zeros((60, 80), np.uint8))
    _expect(scene, "frame-000001.depth.png: expected a single-channel 16-bit")
    (scene / "seq-02" / "frame-000000.color.png").write_bytes(b"\x89PNG garbage")
    _expect(scene, "frame-000000.color.png: cannot decode", split="test")


def test_wrong_depth_size(scene):
    from simloc.format import write_depth_png

    write_depth_png(scene / "seq-01" / "frame-000000.depth.png", np.ones((10, 10), np.float32))
    _expect(scene, "frame-000000.depth.png: depth is 10x10, camera says 80x60")


def test_wrong_colour_size(scene):
    """A colour image of another size than camera.json and the depth images is refused."""
    from simloc.format import write_color_png

    write_color_png(scene / "seq-01" / "frame-000000.color.png", np.zeros((60, 100, 3), np.uint8))
    _expect(scene, "frame-000000.color.png: colour image is 100x60, camera says 80x60")


def test_malformed_camera_json(scene):
    (scene / "camera.json").write_text('{"width": 80}')
    _expect(scene, "camera.json: malformed camera description")
    (scene / "camera.json").write_text("{not json")
    _expect(scene, "camera.json: cannot parse")


def test_skip_bad_frames_with_warning(scene, caplog):
    (scene / "seq-01" / "frame-000001.pose.txt").write_text("1 2 3")
    (scene / "seq-01" / "frame-000002.depth.png").write_bytes(b"junk")
    with caplog.at_level(logging.WARNING, logger="fusionloc.data.reader"):
        r = SevenScenesReader(scene, "train", skip_bad=True)
        assert len(r) == 2  # bad pose dropped at listing
        f = r.read_or_neighbour(1)  # corrupt depth replaced by its neighbour
    assert f.ref.index == 0
    assert "frame-000001.pose.txt" in caplog.text and "frame-000002.depth.png" in caplog.text


def test_split_all_and_find_scenes(tmp_path):
    write_box_dataset(tmp_path / "root" / "b", frames=2)
    write_box_dataset(tmp_path / "root" / "a", frames=2)
    (tmp_path / "root" / "notes").mkdir()
    assert [p.name for p in find_scenes(tmp_path / "root")] == ["a", "b"]
    assert split_sequences(tmp_path / "root" / "a", "all") == [1, 2, 3]
    with pytest.raises(ValueError, match="unknown split 'val'"):
        split_sequences(tmp_path / "root" / "a", "val")
    with pytest.raises(DatasetFormatError, match="no scene folder"):
        find_scenes(tmp_path / "root" / "notes")


def test_split_all_is_the_union_of_the_split_files_that_list_a_sequence(tmp_path):
    """A replayed trajectory is written as a test-only dataset (an empty TrainSplit.txt): 'all'
    is then its test sequences; the named split itself still refuses to be empty."""
    scene = tmp_path / "a"
    write_box_dataset(scene, frames=2)
    (scene / "TrainSplit.txt").write_text("")
    assert split_sequences(scene, "all") == split_sequences(scene, "test")
    with pytest.raises(DatasetFormatError, match="TrainSplit.txt: split file lists no sequence"):
        split_sequences(scene, "train")
    (scene / "TestSplit.txt").write_text("\r\n")
    with pytest.raises(DatasetFormatError, match="neither TrainSplit.txt nor TestSplit.txt lists a sequence"):
        split_sequences(scene, "all")


def test_max_frames_is_even_subset(scene):
    r = SevenScenesReader(scene, "all", max_frames=3)
    assert [f.name for f in r.frames] == ["seq-01/frame-000000", "seq-01/frame-000002",
                                          "seq-02/frame-000002"]
