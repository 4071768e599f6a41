"""`simloc degrade`: a complete, deterministic, resumable degraded dataset (issue 3, §4)."""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest

from simloc.commands.cli import main
from simloc.format import (
    CameraRig,
    PinholeIntrinsics,
    atomic_write_bytes,
    encode_png,
    frame_stem,
    read_depth_png,
    sequence_dir_name,
    write_camera_json,
    write_color_png,
    write_depth_png,
    write_pose,
    write_split,
)
from simloc.sensors.kinect_v1 import DEPTH_EFFECTS
from simloc.sensors.spec import format_sensor_spec, parse_sensor_spec
from simloc.sensors.synthetic import box_on_wall, tilted_plane

H, W = 120, 160


def make_dataset(root, seqs=(1, 2), frames=5, seed=3):
    """A tiny rendered-looking dataset: walls, boxes and tilted planes as ideal depth."""
    root.mkdir(parents=True, exist_ok=True)
    K = PinholeIntrinsics(146.25, 146.25, 80.0, 60.0)
    write_camera_json(root / "camera.json", CameraRig(width=W, height=H, depth=K, color=K))
    write_split(root / "TrainSplit.txt", [seqs[0]])
    write_split(root / "TestSplit.txt", list(seqs[1:]))
    rng = np.random.default_rng(0)
    for s in seqs:
        d = root / sequence_dir_name(s)
        d.mkdir()
        for i in range(frames):
            stem = frame_stem(i)
            if i % 2:
                ideal = box_on_wall(1.0 + 0.1 * i, 3.0, box=(30, 90, 60, 110), h=H, w=W)
            else:
                ideal = tilted_plane(2.0 + 0.1 * i, 30.0, K=K.matrix(), h=H, w=W)
            ideal[:5, :5] = 0.0  # nothing hit
            flags = np.zeros((H, W), np.uint8)
            flags[10:20, 10:30] = 1
            write_color_png(d / f"{stem}.color.png", rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
            write_depth_png(d / f"{stem}.depth.png", ideal)
            write_depth_png(d / f"{stem}.depth.ideal.png", ideal)
            atomic_write_bytes(d / f"{stem}.material.png", encode_png(flags, rgb=False))
            T = np.eye(4)
            T[:3, 3] = [0.01 * i, 0.0, 0.0]
            write_pose(d / f"{stem}.pose.txt", T)
    manifest = {
        "simloc_version": "0.1.0", "scene": "test", "sensor": {"name": "ideal", "params": {}},
        "seed": seed, "width": W, "height": H, "fps": 30.0, "sequences": list(seqs),
        "train_sequences": [seqs[0]], "test_sequences": list(seqs[1:]),
        "frames_per_sequence": {str(s): frames for s in seqs}, "complete": True,
    }
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


def depth_bytes(root, seqs=(1, 2), frames=5):
    return [(root / sequence_dir_name(s) / f"{frame_stem(i)}.depth.png").read_bytes()
            for s in seqs for i in range(frames)]


def test_degrade_writes_a_complete_dataset(tmp_path):
    src = make_dataset(tmp_path / "in")
    dst = tmp_path / "out"
    assert main(["degrade", "--in", str(src), "--out", str(dst), "--sensor", "kinect_v1",
                 "--noise-scale", "1.5", "--off", "vignetting", "grazing", "--workers", "1"]) == 0
    m = json.loads((dst / "manifest.json").read_text())
    assert m["complete"] is True and m["sensor"]["name"] == "kinect_v1"
    assert m["sensor"]["params"]["noise_scale"] == 1.5
    assert set(m["sensor"]["params"]["off"]) == {"vignetting", "grazing"}
    assert m["degraded_from"]["sensor"] == {"name": "ideal", "params": {}}
    assert m["sensor"]["resolution"]["factor"] == 4 and m["sensor"]["resolution"]["depth_resample"] == "nearest"
    assert m["seed"] == 3 and m["frames_per_sequence"] == {"1": 5, "2": 5}
    for name in ("camera.json", "TrainSplit.txt", "TestSplit.txt"):
        assert (dst / name).read_bytes() == (src / name).read_bytes()
    for s in (1, 2):
        for i in range(5):
            stem = frame_stem(i)
            for suffix in ("color.png", "pose.txt", "depth.ideal.png", "material.png"):
                a, b = src / sequence_dir_name(s) / f"{stem}.{suffix}", dst / sequence_dir_name(s) / f"{stem}.{suffix}"
                assert a.read_bytes() == b.read_bytes()
                assert os.stat(a).st_ino == os.stat(b).st_ino  # linked, same file system
            ideal = read_depth_png(src / sequence_dir_name(s) / f"{stem}.depth.ideal.png")
            depth = read_depth_png(dst / sequence_dir_name(s) / f"{stem}.depth.png")
            assert depth.shape == ideal.shape
            assert (depth[14:16, 14:26] == 0).all()  # IR-absorbing material (edges shift laterally)
            # the 8 dead columns of the physical 640-wide sensor: 2 at 160 px (simloc.sensors.scale)
            assert (depth[:, -2:] == 0).all() and (depth[:, -3] > 0).any()
            valid = depth > 0
            assert 0.5 < valid.mean() < 1.0
            err = np.abs(depth - ideal)[valid]
            assert (err > 0).mean() > 0.3  # noisy and quantised
            assert np.median(err) < 0.02


def test_degrade_is_deterministic_across_workers_and_resumable(tmp_path):
    src = make_dataset(tmp_path / "in")
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["degrade", "--in", str(src), "--out", str(a), "--workers", "1"]) == 0
    assert main(["degrade", "--in", str(src), "--out", str(b), "--workers", "2"]) == 0
    assert depth_bytes(a) == depth_bytes(b)
    # interrupt: frames lose their pose (written last) and depth; the rerun restores them
    for i in (1, 3):
        (b / "seq-02" / f"{frame_stem(i)}.pose.txt").unlink()
        (b / "seq-02" / f"{frame_stem(i)}.depth.png").unlink()
    m = json.loads((b / "manifest.json").read_text())
    m["complete"] = False
    (b / "manifest.json").write_text(json.dumps(m))
    assert main(["degrade", "--in", str(src), "--out", str(b), "--workers", "2"]) == 0
    assert depth_bytes(a) == depth_bytes(b)
    assert json.loads((b / "manifest.json").read_text())["complete"] is True
    # another noise scale into the same folder is refused, other seed differs
    assert main(["degrade", "--in", str(src), "--out", str(b), "--noise-scale", "2"]) == 2
    src2 = make_dataset(tmp_path / "in2", seed=4)
    c = tmp_path / "c"
    assert main(["degrade", "--in", str(src2), "--out", str(c), "--workers", "1"]) == 0
    assert depth_bytes(a) != depth_bytes(c)


def test_degrade_with_everything_off_keeps_the_ideal_depth(tmp_path):
    src = make_dataset(tmp_path / "in", seqs=(1,), frames=3)
    dst = tmp_path / "out"
    assert main(["degrade", "--in", str(src), "--out", str(dst), "--noise-scale", "0",
                 "--off", *DEPTH_EFFECTS, "--workers", "1"]) == 0
    for i in range(3):
        stem = frame_stem(i)
        ideal = cv2.imread(str(src / "seq-01" / f"{stem}.depth.ideal.png"), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(dst / "seq-01" / f"{stem}.depth.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(depth, ideal)


def test_degrade_errors(tmp_path, capsys):
    src = make_dataset(tmp_path / "in", seqs=(1,), frames=2)
    assert main(["degrade", "--in", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert main(["degrade", "--in", str(src), "--out", str(src)]) == 2
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "o"), "--off", "nope"]) == 2
    assert "unknown effect" in capsys.readouterr().err
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "o"), "--sensor", "nope"]) == 2
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "o"), "--sensor-param", "x"]) == 2
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "o"),
                 "--sensor-param", "no_such_param=1"]) == 2
    assert "unknown parameter" in capsys.readouterr().err
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "p"), "--workers", "1",
                 "--sensor-param", "max_depth=2.5", "--near-mode"]) == 0
    params = json.loads((tmp_path / "p" / "manifest.json").read_text())["sensor"]["params"]
    assert params["max_depth"] == 2.5 and params["near_mode"] is True
    (src / "seq-01" / f"{frame_stem(0)}.depth.ideal.png").unlink()
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "o2")]) == 2
    assert "depth.ideal.png" in capsys.readouterr().err


def test_parse_sensor_spec():
    assert parse_sensor_spec("kinect_v1") == ("kinect_v1", {})
    assert parse_sensor_spec("kinect_v1@2:shadows=off,grazing=off") == (
        "kinect_v1", {"noise_scale": 2.0, "off": ["shadows", "grazing"]})
    assert parse_sensor_spec("kinect_v1:noise=on") == ("kinect_v1", {})
    with pytest.raises(ValueError):
        parse_sensor_spec("kinect_v1@x")
    with pytest.raises(ValueError):
        parse_sensor_spec("kinect_v1:shadows")
    for spec in ("kinect_v1", "kinect_v1@0.5", "kinect_v1@2:shadows=off,grazing=off"):
        assert format_sensor_spec(*parse_sensor_spec(spec)) == spec


def test_parse_sensor_params_reads_json_values():
    from simloc.sensors.spec import parse_sensor_params

    assert parse_sensor_params(["max_depth=3.5", "off=[\"shadows\"]", "near_mode=true", "name=plain text"]) == {
        "max_depth": 3.5, "off": ["shadows"], "near_mode": True, "name": "plain text"}
    for bad in ("x", "=1"):
        with pytest.raises(ValueError, match="--sensor-param expects KEY=VALUE"):
            parse_sensor_params([bad])


def test_link_or_copy_falls_back_to_a_copy(tmp_path, monkeypatch):
    from simloc.dataset import degrade
    src = tmp_path / "a.png"
    src.write_bytes(b"data")
    dst = tmp_path / "b.png"
    dst.write_bytes(b"stale")

    def no_link(a, b):
        raise OSError("cross-device link")

    monkeypatch.setattr(degrade.os, "link", no_link)
    degrade.link_or_copy(src, dst)
    assert dst.read_bytes() == b"data" and os.stat(src).st_ino != os.stat(dst).st_ino
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.timeout(300)
def test_workers_start_cleanly_after_the_parent_used_opencv_threads(tmp_path):
    """A forked worker would inherit a dead OpenCV thread pool and hang; degrade spawns."""
    threads = cv2.getNumThreads()
    try:
        cv2.setNumThreads(2)
        cv2.GaussianBlur(np.zeros((480, 640), np.float32), (31, 31), 0)
        src = make_dataset(tmp_path / "in", frames=4)
        assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "out"), "--workers", "2"]) == 0
    finally:
        cv2.setNumThreads(threads)
    assert len(list((tmp_path / "out").glob("seq-*/frame-*.depth.png"))) == 8
