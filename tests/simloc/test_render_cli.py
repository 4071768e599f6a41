"""simloc render end to end: layout, determinism over workers, resume after a kill, shards,
and a clear error for every bad input."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from simloc.format import read_camera_json, read_depth_png, read_pose, read_split
from simloc.geometry import rigidity_error
from tests.conftest import ROOT, SMALL, run_cli, run_main


def _copy_of(ref: Path, dst: Path) -> Path:
    shutil.copytree(ref, dst)
    return dst


def file_bytes(root: Path) -> dict:
    """Every file under root except manifest.json (its timestamp differs between runs)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "manifest.json"}


def byte_differences(got: Path, ref: Path) -> list[str]:
    """What differs between two renders' files (file_bytes), each PNG said to differ in its bytes
    only (the same pixels: the encoder) or in its pixels (how many, the largest difference): a
    failure that happens once in many runs then says where to look."""
    import cv2

    a, b = file_bytes(got), file_bytes(ref)
    out = [f"{k}: missing in {got}" for k in sorted(b.keys() - a.keys())]
    out += [f"{k}: not in {ref}" for k in sorted(a.keys() - b.keys())]
    for k in sorted(a.keys() & b.keys()):
        if a[k] == b[k]:
            continue
        what = f"{len(a[k])} against {len(b[k])} bytes"
        if k.endswith(".png"):
            pa, pb = (cv2.imdecode(np.frombuffer(x, np.uint8), cv2.IMREAD_UNCHANGED) for x in (a[k], b[k]))
            if pa is None or pb is None or pa.shape != pb.shape:
                what += ", undecodable or of another shape"
            else:
                d = np.abs(pa.astype(np.int64) - pb.astype(np.int64))
                what += (", the same pixels (the encoder)" if not d.any()
                         else f", {int((d.reshape(d.shape[0], d.shape[1], -1) > 0).any(axis=2).sum())} pixels "
                              f"differ (largest {int(d.max())})")
        out.append(f"{k}: {what} (files kept under {got} and {ref})")
    return out


def test_byte_differences_tell_an_encoder_difference_from_a_pixel_difference(tmp_path):
    import zlib

    from simloc.format import png

    img = np.arange(48, dtype=np.uint16).reshape(6, 8) * 500
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "x.depth.png").write_bytes(png.encode(img))
    assert byte_differences(tmp_path / "a", tmp_path / "b") == []
    # the same pixels through another deflate (zlib level 9): other bytes, the encoder's doing
    header = png.encode(img)[16:29]  # IHDR's 13 bytes, after the signature, length and type
    deflated = zlib.compress(png.sub_filtered_rows(img).tobytes(), 9)
    (tmp_path / "a" / "x.depth.png").write_bytes(
        png.SIGNATURE + png._chunk(b"IHDR", header) + png._chunk(b"IDAT", deflated) + png._chunk(b"IEND", b""))
    (msg,) = byte_differences(tmp_path / "a", tmp_path / "b")
    assert "the same pixels (the encoder)" in msg
    img2 = img.copy()
    img2[2, 3] += 1
    (tmp_path / "a" / "x.depth.png").write_bytes(png.encode(img2))
    (msg,) = byte_differences(tmp_path / "a", tmp_path / "b")
    assert "1 pixels differ (largest 1)" in msg


def test_layout_is_7scenes(small_dataset):
    root = small_dataset
    assert read_split(root / "TrainSplit.txt") == [1, 2]
    assert read_split(root / "TestSplit.txt") == [3]
    rig = read_camera_json(root / "camera.json")
    assert (rig.width, rig.height) == (160, 120)
    assert rig.depth.fx == pytest.approx(585 * 160 / 640)
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["complete"] and manifest["sensor"]["name"] == "ideal" and manifest["scene"] == "room"
    for seq in (1, 2, 3):
        d = root / f"seq-{seq:02d}"
        names = sorted(p.name for p in d.iterdir())
        poses = [n for n in names if "pose" in n]
        assert all(n.endswith(".pose.txt") for n in poses)  # nothing else says "pose"
        assert [int(n[6:12]) for n in poses] == list(range(40))  # contiguous from 000000
        for n in poses:
            assert rigidity_error(read_pose(d / n)) < 1e-8
        raw = __import__("cv2").imread(str(d / "frame-000000.depth.png"), -1)
        assert raw.dtype == np.uint16 and raw.shape == (120, 160)
        depth = read_depth_png(d / "frame-000000.depth.png")
        valid = depth[depth > 0]
        assert valid.min() >= 0.8 and valid.max() <= 4.0  # the ideal sensor's working range
        ideal = read_depth_png(d / "frame-000000.depth.ideal.png")
        both = depth > 0
        np.testing.assert_array_equal(depth[both], ideal[both])


def test_same_seed_same_bytes_whatever_workers(small_ref, tmp_path):
    run_main("render", *SMALL, "--out", tmp_path / "b", "--workers", 2)
    a, b = file_bytes(small_ref), file_bytes(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) > 100
    # the default sensor is kinect_v1: its noise is part of what must be reproducible
    assert json.loads((small_ref / "manifest.json").read_text())["sensor"]["name"] == "kinect_v1"
    assert all(a[k] == b[k] for k in a)
    run_main("render", *SMALL, "--out", tmp_path / "c", "--workers", 1, "--seed", 1)
    c = file_bytes(tmp_path / "c")
    assert c["seq-01/frame-000005.pose.txt"] != a["seq-01/frame-000005.pose.txt"]


def test_resume_after_kill_at_random_frame_gives_identical_bytes(small_ref, tmp_path):
    ref = small_ref
    out = tmp_path / "killed"
    rng = np.random.default_rng(int(time.time()))
    kill_at = int(rng.integers(3, 40))
    p = subprocess.Popen([sys.executable, "-m", "simloc", "render", *map(str, SMALL), "--out", str(out),
                          "--workers", "1"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(out.glob("seq-*/*.pose.txt"))) < kill_at:
        time.sleep(0.01)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    n_before = len(list(out.glob("seq-*/*.pose.txt")))
    assert 0 < n_before < 60, f"kill at {kill_at} landed after {n_before} frames"
    r = run_main("render", *SMALL, "--out", out, "--workers", 2, "--resume")
    assert "already there" in r.stdout
    assert byte_differences(out, ref) == []
    assert not list(out.rglob("*.tmp"))


def test_shards_merge_by_copying_folders(small_ref, tmp_path):
    full = small_ref
    merged = tmp_path / "merged"
    for i in (1, 2):
        part = tmp_path / f"part{i}"
        run_main("render", *SMALL, "--out", part, "--workers", 1, "--shard", f"{i}/2")
        shutil.copytree(part, merged, dirs_exist_ok=True)
    assert byte_differences(merged, full) == []


def test_resume_refuses_different_settings(small_ref, tmp_path):
    out = _copy_of(small_ref, tmp_path / "d")
    p = run_main("render", *SMALL, "--out", out, "--resume", "--seed", 5, check=False)
    assert p.returncode == 2 and "different settings" in p.stderr and "seed" in p.stderr


@pytest.mark.parametrize("args,message", [
    (["--scene", "no-such-scene", "--frames", 10], r"unknown scene 'no-such-scene'; known scenes: .*room"),
    (["--frames", 0], r"argument --frames: expected an integer in 1\.\.10000000, got 0"),
    (["--frames", -5], r"argument --frames: expected an integer in 1\.\.10000000, got -5"),
    (["--frames", 4, "--sequences", 6], r"--frames 4 is fewer than the 6 sequences"),
    (["--frames", 10, "--sequences", 3, "--test-sequences", 3], r"--test-sequences must be between 1 and 2"),
    (["--frames", 10, "--shard", "3/2"], r"--shard must be I/N"),
    (["--frames", 10, "--shard", "x"], r"--shard expects I/N"),
    (["--frames", 10, "--sensor", "laser"], r"unknown sensor 'laser'; known: .*ideal"),
    (["--scene", "missing.toml", "--frames", 10], r"missing.toml: scene file not found"),
    (["--scene", "missing.obj", "--frames", 10], r"missing.obj: mesh file not found"),
])
def test_bad_input_gives_clear_error_and_no_traceback(tmp_path, args, message):
    p = run_main("render", *args, "--out", tmp_path / "o", "--no-progress", check=False)
    assert p.returncode == 2
    assert re.search(message, p.stderr), p.stderr
    assert "Traceback" not in p.stderr


def test_the_console_command_refuses_in_one_line_without_a_traceback(tmp_path):
    """The refusals above run through `main` in this process; here the same through a fresh
    `python -m simloc`, which is what a user types (its exit status and stderr)."""
    p = run_cli("render", "--scene", "no-such-scene", "--frames", 10, "--out", tmp_path / "o", check=False)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "unknown scene 'no-such-scene'" in p.stderr, p.stderr
    assert not (tmp_path / "o").exists()


def test_existing_output_needs_resume_or_force(tmp_path):
    out = tmp_path / "d"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    p = run_main("render", *SMALL, "--out", out, check=False)
    assert p.returncode == 2 and "exists and is not empty" in p.stderr and "--force" in p.stderr
    # without a simloc manifest the folder is not simloc's: --force refuses and removes nothing
    (out / "seq-05").mkdir()
    (out / "seq-05" / "frame-000000.pose.txt").write_text("a real 7-Scenes frame")
    p = run_main("render", *SMALL, "--out", out, "--force", check=False)
    assert p.returncode == 2 and "no manifest.json" in p.stderr, p.stderr
    assert (out / "seq-05" / "frame-000000.pose.txt").is_file() and (out / "notes.txt").is_file()


def test_force_removes_only_what_the_manifest_lists(small_ref, tmp_path):
    out = _copy_of(small_ref, tmp_path / "d")
    (out / "notes.txt").write_text("mine")
    (out / "seq-01" / "mydata.txt").write_text("mine too")
    (out / "seq-09").mkdir()
    (out / "seq-09" / "frame-000000.pose.txt").write_text("not listed: seq-09 is no sequence of this run")
    run_main("render", *SMALL, "--out", out, "--force", "--workers", 1, "--seed", 3)
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "seq-01" / "mydata.txt").read_text() == "mine too"
    assert (out / "seq-09" / "frame-000000.pose.txt").is_file()
    assert len(list(out.glob("seq-0[123]/*.pose.txt"))) == 60
    assert json.loads((out / "manifest.json").read_text())["seed"] == 3


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_unwritable_output(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    p = run_main("render", *SMALL, "--out", ro / "d", check=False)
    assert p.returncode == 2 and "not writable" in p.stderr


def test_unwritable_output_path_under_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    p = run_main("render", *SMALL, "--out", f / "d", check=False)
    assert p.returncode == 2 and "not writable" in p.stderr


def test_scenes_and_info_commands(small_dataset):
    p = run_main("scenes")
    first = [line.split()[0] for line in p.stdout.splitlines()]
    assert "room" in first
    p = run_main("info", small_dataset)
    assert "120 frames in 3 sequences" in p.stdout
    assert p.stdout.count("complete") >= 3 and "INCOMPLETE" not in p.stdout
    s = json.loads(run_main("info", small_dataset, "--json").stdout)
    assert s["frames"] == 120 and s["valid_depth"] > 0.8


def test_7scenes_rig_colour_camera_sees_what_registration_predicts(tmp_path):
    """With --rig 7scenes the colour image comes from an f=525 camera beside the depth camera:
    registering depth pixels into it (camera.json's T_color_depth) finds the colours that the
    registered rig shows at those depth pixels (baked lighting is view-independent)."""
    import cv2

    args = ["--scene", "room", "--frames", 4, "--sequences", 2, "--test-sequences", 1,
            "--width", 160, "--height", 120, "--workers", 1, "--sensor", "ideal", "--no-progress"]
    run_main("render", *args, "--out", tmp_path / "reg", "--rig", "registered")
    run_main("render", *args, "--out", tmp_path / "7s", "--rig", "7scenes")
    rig = read_camera_json(tmp_path / "7s" / "camera.json")
    assert not rig.registered and rig.color.fx == pytest.approx(525 * 160 / 640)
    assert np.linalg.norm(np.asarray(rig.T_color_depth)[:3, 3]) == pytest.approx(0.0257, abs=1e-3)
    f = "seq-01/frame-000001"
    assert (tmp_path / "reg" / f"{f}.pose.txt").read_bytes() == (tmp_path / "7s" / f"{f}.pose.txt").read_bytes()
    depth = read_depth_png(tmp_path / "7s" / f"{f}.depth.ideal.png")
    reg_rgb = cv2.imread(str(tmp_path / "reg" / f"{f}.color.png"))[..., ::-1].astype(int)
    col_rgb = cv2.imread(str(tmp_path / "7s" / f"{f}.color.png"))[..., ::-1].astype(int)
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    Kd, Kc, T = rig.depth.matrix(), rig.color.matrix(), np.asarray(rig.T_color_depth)
    X = np.column_stack([(u + 0.5 - Kd[0, 2]) / Kd[0, 0] * z, (v + 0.5 - Kd[1, 2]) / Kd[1, 1] * z, z])
    Xc = X @ T[:3, :3].T + T[:3, 3]
    uc = np.rint(Xc[:, 0] / Xc[:, 2] * Kc[0, 0] + Kc[0, 2] - 0.5).astype(int)
    vc = np.rint(Xc[:, 1] / Xc[:, 2] * Kc[1, 1] + Kc[1, 2] - 0.5).astype(int)
    ok = (uc >= 0) & (uc < 160) & (vc >= 0) & (vc < 120)
    diff = np.abs(col_rgb[vc[ok], uc[ok]] - reg_rgb[v[ok], u[ok]]).max(axis=1)
    assert np.mean(diff < 40) > 0.95  # same surface points (texture filtering and edges differ)
    unregistered = np.abs(col_rgb[v[ok], u[ok]] - reg_rgb[v[ok], u[ok]]).max(axis=1)
    assert np.mean(diff) < 0.5 * np.mean(unregistered)  # ignoring the rig would be clearly wrong
