"""Trajectory import: 7-Scenes sequence folders and TUM files round-trip; replayed renders
write exactly the given poses."""

from __future__ import annotations

import re

import numpy as np
import pytest
import trimesh

from simloc.format import read_pose, read_split
from simloc.geometry import axis_angle_to_rotation
from simloc.render.trajectory_io import (
    Trajectory,
    TrajectoryError,
    load_replay,
    read_sevenscenes_sequence,
    read_trajectory,
    read_tum,
    write_tum,
)
from tests.conftest import run_main


def _poses(n, rng, center=(0.0, 0.0, 0.3), radius=2.5):
    """Poses on a ring around `center`, looking roughly at it, with random tilts."""
    from simloc.geometry import look_at

    a = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 0.3)
    out = []
    for t in a:
        eye = np.array([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t), 1.0 + rng.uniform(-0.2, 0.2)])
        T = look_at(eye, center)
        T[:3, :3] = T[:3, :3] @ axis_angle_to_rotation(rng.normal(0, 0.05, 3))
        out.append(T)
    return np.stack(out)


def _write_real_7scenes_pose(path, T):
    """As the real files: tab-separated with a trailing tab, CRLF, 3-digit exponents."""
    def fmt(v):
        m, e = f"{v:.7e}".split("e")
        return f"{m}e{int(e):+04d}"
    path.write_bytes("".join("\t".join(fmt(v) for v in row) + "\t\r\n" for row in T).encode())


def test_sevenscenes_folder_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    T = _poses(7, rng)
    seq = tmp_path / "seq-01"
    seq.mkdir()
    for i, Ti in enumerate(T):
        _write_real_7scenes_pose(seq / f"frame-{i:06d}.pose.txt", Ti)
    (seq / "frame-000000.color.png").write_bytes(b"")  # other files are ignored
    got = read_sevenscenes_sequence(seq)
    np.testing.assert_allclose(got.T_world_cam, T, atol=5e-7)  # 8 significant digits in the files
    raw = (seq / "frame-000000.pose.txt").read_bytes().decode()
    assert re.search(r"\de[+-]\d{3}\t\r\n", raw)  # the test file really has the quirks
    assert read_trajectory(seq).T_world_cam.shape == (7, 4, 4)


def test_tum_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    T = _poses(25, rng)
    ts = 1305031102.175304 + np.arange(25) / 30.0
    write_tum(tmp_path / "traj.txt", Trajectory(T, ts))
    got = read_tum(tmp_path / "traj.txt")
    np.testing.assert_allclose(got.T_world_cam, T, atol=1e-8)
    np.testing.assert_allclose(got.timestamps, ts, atol=1e-6)
    # the TUM convention: translation then quaternion (qx qy qz qw), scalar last
    line = (tmp_path / "traj.txt").read_text().splitlines()[1].split()
    from simloc.geometry import rotation_to_quaternion

    q = rotation_to_quaternion(T[0, :3, :3])
    np.testing.assert_allclose([float(x) for x in line[1:4]], T[0, :3, 3], atol=1e-8)
    np.testing.assert_allclose([float(x) for x in line[4:8]], [q[1], q[2], q[3], q[0]], atol=1e-8)


def test_trajectory_errors_name_the_file_and_line(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("# header\n0 1 2 3 0 0 0 1\n1 2 3\n")
    with pytest.raises(TrajectoryError, match=r"bad\.txt:3: expected 8 numbers"):
        read_tum(bad)
    (tmp_path / "empty.txt").write_text("# only comments\n")
    with pytest.raises(TrajectoryError, match="no poses"):
        read_tum(tmp_path / "empty.txt")
    (tmp_path / "noposes").mkdir()
    with pytest.raises(TrajectoryError, match="no frame-XXXXXX.pose.txt"):
        read_trajectory(tmp_path / "noposes")
    with pytest.raises(TrajectoryError, match="not found"):
        read_trajectory(tmp_path / "nothing")


def test_replay_renders_exactly_the_given_poses(tmp_path):
    box = trimesh.creation.box(extents=[1.0, 0.8, 0.6])
    box.apply_translation([0, 0, 0.3])
    box.export(tmp_path / "box.ply")
    rng = np.random.default_rng(2)
    T1, T2 = _poses(6, rng), _poses(4, rng, radius=2.0)
    write_tum(tmp_path / "a.txt", Trajectory(T1))
    seq = tmp_path / "given" / "seq-01"
    seq.mkdir(parents=True)
    for i, Ti in enumerate(T2):
        _write_real_7scenes_pose(seq / f"frame-{i:06d}.pose.txt", Ti)
    out = tmp_path / "out"
    run_main("render", "--scene", tmp_path / "box.ply", "--trajectory", tmp_path / "a.txt", "--trajectory", seq,
            "--width", 64, "--height", 48, "--workers", 1, "--out", out, "--no-progress")
    given = [read_tum(tmp_path / "a.txt").T_world_cam, read_sevenscenes_sequence(seq).T_world_cam]
    for k, G in enumerate(given, 1):
        files = sorted((out / f"seq-{k:02d}").glob("*.pose.txt"))
        assert len(files) == len(G)
        W = np.stack([read_pose(f) for f in files])
        np.testing.assert_allclose(W, G, rtol=0, atol=1e-9)  # written = given (to the file's 11 digits)
    assert read_split(out / "TestSplit.txt") == [2] and read_split(out / "TrainSplit.txt") == [1]
    # a whole 7-Scenes scene folder keeps its sequence numbers and its test split
    (tmp_path / "given" / "TestSplit.txt").write_text("sequence1\r\n")
    rep = load_replay([str(tmp_path / "given")])
    assert list(rep.sequences) == [1] and rep.test == [1]
    p = run_main("render", "--scene", tmp_path / "box.ply", "--trajectory", seq, "--frames", 10, "--out",
                tmp_path / "o2", check=False)
    assert p.returncode == 2 and "--frames cannot be combined with --trajectory" in p.stderr


def test_pose_files_with_the_quirks_of_other_datasets_are_read(tmp_path):
    """Pose files in 7-Scenes naming as other datasets write them, generated with their quirks:
    comma-separated with 17 digits (vReLoc) and space-separated with CRLF, no final newline and
    3-digit exponents (BundleFusion)."""
    from tests.conftest import write_bundlefusion_like_frames, write_vreloc_like_frame

    written = write_bundlefusion_like_frames(tmp_path / "bf", seed=2)
    t = read_sevenscenes_sequence(tmp_path / "bf")
    np.testing.assert_array_equal(t.T_world_cam, written)
    np.testing.assert_array_equal(t.T_world_cam[0], np.eye(4))
    assert b"e-00" in (tmp_path / "bf" / "frame-000001.pose.txt").read_bytes()
    T = write_vreloc_like_frame(tmp_path / "vr", seed=2)
    np.testing.assert_array_equal(read_sevenscenes_sequence(tmp_path / "vr").T_world_cam[0], T)


def test_real_pose_files_of_other_datasets_are_read():
    """The same on the real files (opt-in: SIMLOC_REALDATA=DIR)."""
    from tests.conftest import realdata

    bf = realdata("bundlefusion-structure")
    vr = realdata("vreloc-realsense")
    t = read_sevenscenes_sequence(bf)
    assert t.T_world_cam.shape == (2, 4, 4)
    np.testing.assert_allclose(t.T_world_cam[0], np.eye(4), atol=1e-6)  # frame 0 is the identity
    np.testing.assert_allclose(t.T_world_cam[1, 0, :2], [0.999998, 0.00174498])
    v = read_sevenscenes_sequence(vr)
    np.testing.assert_allclose(v.T_world_cam[0, 0, 3], -0.250351062061)


def test_trajectory_align_stands_a_foreign_path_upright_in_the_volume():
    from simloc.render.trajectory import plan_sequence
    from simloc.render.trajectory_io import align_to_volume
    from simloc.scene.build import build_scene
    from simloc.scene.library import resolve_scene

    built = build_scene(resolve_scene("sim-chess"), texel_scale=0.2)
    T = plan_sequence(built, 0, 6, 300, seed=0)  # upright, in the scene's frame
    G = np.eye(4)  # a foreign world frame: tilted by 100 degrees and far away
    G[:3, :3] = axis_angle_to_rotation(np.array([1.0, 0.4, -0.3]) / np.linalg.norm([1.0, 0.4, -0.3]) * 1.75)
    G[:3, 3] = [12.0, -7.0, 3.0]
    given = G @ T
    cam = built.spec.camera
    A = align_to_volume(given, cam.volume_min, cam.volume_max)
    out = A @ given
    # rigid: relative motion between frames is untouched
    rel = lambda X: np.linalg.inv(X[:-1]) @ X[1:]  # noqa: E731
    np.testing.assert_allclose(rel(out), rel(given), atol=1e-9)
    # upright: the cameras' x axes are horizontal again (up to the planner's 3-degree roll), and the
    # foreign tilt is undone up to a yaw
    assert np.median(np.abs(out[:, 2, 0])) < np.sin(np.radians(3))
    M = A @ G
    assert M[2, 2] > np.cos(np.radians(2))
    # centred: xy mid-extent and median height at the volume's centre
    P = out[:, :3, 3]
    centre = (np.asarray(cam.volume_min) + np.asarray(cam.volume_max)) / 2
    np.testing.assert_allclose((P[:, :2].min(0) + P[:, :2].max(0)) / 2, centre[:2], atol=1e-9)
    np.testing.assert_allclose(np.median(P[:, 2]), centre[2], atol=1e-9)


def test_render_with_trajectory_align_writes_the_moved_poses(tmp_path):
    import json

    box = trimesh.creation.box(extents=[1.0, 0.8, 0.6])
    box.apply_translation([0, 0, 0.3])
    box.export(tmp_path / "box.ply")
    T = _poses(8, np.random.default_rng(3))
    T[:, :3, 3] += [100.0, -50.0, 20.0]  # far from the scene
    write_tum(tmp_path / "far.txt", Trajectory(T))
    out = tmp_path / "out"
    run_main("render", "--scene", tmp_path / "box.ply", "--trajectory", tmp_path / "far.txt", "--trajectory-align",
            "--width", 48, "--height", 36, "--workers", 1, "--out", out, "--no-progress")
    W = np.stack([read_pose(f) for f in sorted((out / "seq-01").glob("*.pose.txt"))])
    A = np.asarray(json.loads((out / "manifest.json").read_text())["trajectory_alignment"])
    np.testing.assert_allclose(W, A @ read_tum(tmp_path / "far.txt").T_world_cam, atol=1e-9)
    assert np.linalg.norm(W[:, :2, 3].mean(0)) < 0.5  # centred on the orbit around the box
    p = run_main("render", "--scene", tmp_path / "box.ply", "--trajectory-align", "--out", tmp_path / "o", check=False)
    assert p.returncode == 2 and "--trajectory-align needs --trajectory" in p.stderr
