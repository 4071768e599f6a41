"""New views of a digital twin: `simloc render --scene TWIN.ply [--trajectory DIR --jitter ... --copies K]`.

A rendered room (ideal sensor) is fused from its training sequences; the twin drawn at the source's
own poses must reproduce the source's ideal depth, and jittered views must stay within their bounds
and in the room's free space.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from simloc.dataset.reconstruct import ReconstructConfig, reconstruct
from simloc.format import read_color, read_depth_png, read_pose, world_frame_of
from simloc.render import twin
from simloc.render.trajectory_io import Replay, Trajectory
from simloc.scene.build import FreeSpace
from simloc.sensors.base import FLAG_UNOBSERVED
from tests.conftest import run_main


def _frames(root, seq):
    return sorted((root / f"seq-{seq:02d}").glob("*.pose.txt"))


@pytest.fixture(scope="module")
def room_twin(small_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("twin") / "room.ply"
    reconstruct(ReconstructConfig(data=str(small_dataset), out=str(out), progress=False))
    return out


def test_twin_at_the_source_poses_reproduces_the_source_depth(small_dataset, room_twin, tmp_path):
    out = tmp_path / "replay"
    run_main("render", "--scene", room_twin, "--trajectory", small_dataset / "seq-01", "--sensor", "ideal",
            "--width", 160, "--height", 120, "--out", out, "--workers", 1, "--no-progress")
    errs, covered, colour = [], [], []
    for pose in _frames(out, 1):
        stem = str(pose)[: -len(".pose.txt")]
        src = str(small_dataset / "seq-01" / pose.name)[: -len(".pose.txt")]
        np.testing.assert_array_equal(read_pose(pose), read_pose(src + ".pose.txt"))  # exact replay
        d, ref = read_depth_png(stem + ".depth.ideal.png"), read_depth_png(src + ".depth.ideal.png")
        ok = (d > 0) & (ref > 0)
        errs.append(np.abs(d[ok] - ref[ok]))
        covered.append(ok.sum() / (ref > 0).sum())
        import cv2

        flags = cv2.imread(stem + ".material.png", cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal((flags & FLAG_UNOBSERVED) != 0, d == 0)  # unobserved = no twin surface
        colour.append(np.abs(read_color(stem + ".color.png")[ok].astype(int) - read_color(src + ".color.png")[ok]))
    err = np.concatenate(errs)
    assert np.median(err) < 0.005  # issue 13: median error under 5 mm
    assert np.mean(err < 0.05) > 0.97 and np.median(covered) > 0.9
    assert np.median(np.concatenate(colour)) <= 12  # the recorded appearance, unlit
    m = json.loads((out / "manifest.json").read_text())
    assert m["world_frame"] == world_frame_of(small_dataset) == world_frame_of(out)
    assert m["twin"]["source"]["data"] == str(small_dataset.resolve()) and "unobserved" in m["files"]["material"]


def test_jittered_views_stay_in_bounds_and_in_free_space(small_dataset, room_twin, room_built, tmp_path):
    args = ["render", "--scene", room_twin, "--trajectory", small_dataset / "seq-01", "--sensor", "ideal",
            "--width", 160, "--height", 120, "--jitter", "0.2m,15deg", "--copies", 2, "--seed", 5, "--no-progress"]
    run_main(*args, "--out", tmp_path / "a", "--workers", 1)
    m = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert m["train_sequences"] == [1, 2] and m["sequence_sources"]["2"] == {"sequence": 1, "copy": 1}
    assert m["jitter"]["max_translation_m"] == 0.2 and m["max_unobserved"] == 0.2
    src = [read_pose(p) for p in _frames(small_dataset, 1)]
    moved = {}
    for seq in (1, 2):
        poses = [read_pose(p) for p in _frames(tmp_path / "a", seq)]
        assert len(poses) == len(src)
        for k, (T, S) in enumerate(zip(poses, src)):
            dt = np.linalg.norm(T[:3, 3] - S[:3, 3])
            dang = np.degrees(np.arccos(np.clip(T[:3, 2] @ S[:3, 2], -1, 1)))
            assert dt <= 0.2 + 1e-9 and dang <= 15 + 1e-6
            if dt > 0:
                d = read_depth_png(str(_frames(tmp_path / "a", seq)[k])[:-9] + ".depth.ideal.png")
                assert np.mean(d == 0) <= 0.2  # re-drawn otherwise
        moved[seq] = np.array([T[:3, 3] for T in poses])
        # in the room's true free space (the twin's free space is checked along the path)
        assert room_built.free.clearance_at(moved[seq]).min() > 0.05
    assert np.median(np.linalg.norm(moved[1] - moved[2], axis=1)) > 0.05  # two different copies
    # same seed, same poses, whatever the number of workers
    run_main(*args, "--out", tmp_path / "b", "--workers", 2)
    for p in _frames(tmp_path / "a", 2):
        assert p.read_bytes() == (tmp_path / "b" / "seq-02" / p.name).read_bytes()


def test_perturbations_fill_and_respect_their_bounds():
    j = twin.parse_jitter("0.2m,15deg")
    assert j.max_translation == 0.2 and j.max_rotation == pytest.approx(np.radians(15))
    rng = np.random.default_rng(0)
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    ts, angs = [], []
    for _ in range(2000):
        R, t = twin.perturbation(j, rng)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        P = twin.perturb(T, R, t)
        ts.append(np.linalg.norm(P[:3, 3] - T[:3, 3]))
        angs.append(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    ts, angs = np.array(ts), np.array(angs)
    assert ts.max() <= 0.2 and angs.max() <= 15 + 1e-9
    assert np.mean(ts > 0.1) == pytest.approx(7 / 8, abs=0.03)  # uniform in the ball
    assert angs.max() > 14.5


def test_the_previous_pose_follows_the_recorded_motion():
    """Motion blur must see the recorded motion, not the jump between two independent draws."""
    rng = np.random.default_rng(1)
    free = FreeSpace(origin=np.full(3, -5.0), pitch=0.1, clearance=np.ones((100, 100, 100), np.float32))
    T_prev, T = np.eye(4), np.eye(4)
    T[:3, 3] = [0.05, 0.0, 0.01]
    j = twin.Jitter(0.2, np.radians(15))
    Tj, Tpj, *_ = twin.draw_view(lambda P: (None, np.ones((2, 2)), np.zeros((2, 2), np.uint8)), T, T_prev, j, free,
                                 0.2, rng)
    assert not np.allclose(Tj, T)
    np.testing.assert_allclose(np.linalg.inv(Tpj) @ Tj, np.linalg.inv(T_prev) @ T, atol=1e-12)


def test_paths_through_a_surface_are_refused():
    c = np.ones((40, 40, 40), np.float32)
    c[20] = 0.0  # a wall at x = 0 (origin -2, pitch 0.1)
    free = FreeSpace(origin=np.full(3, -2.0), pitch=0.1, clearance=c)
    assert twin.path_is_free(free, np.array([-1.0, 0, 0]), np.array([-0.5, 0, 0]))
    assert not twin.path_is_free(free, np.array([-0.3, 0, 0]), np.array([0.3, 0, 0]))


def test_copies_are_numbered_after_the_given_sequences():
    rep = Replay(sequences={1: Trajectory(np.tile(np.eye(4), (2, 1, 1))), 3: Trajectory(np.tile(np.eye(4), (1, 1, 1)))},
                 test=[3])
    out, src = twin.expand_copies(rep, 2)
    assert sorted(out.sequences) == [1, 3, 4, 6] and src[6] == (3, 1) and out.test == [3, 6]
    assert twin.expand_copies(rep, 2, keep_test=False)[0].test == []


@pytest.mark.parametrize("text", ["0.2,15", "0.2m", "-1m,5deg", "0.2m,200deg", "xm,ydeg"])
def test_bad_jitter_is_refused(text):
    with pytest.raises(twin.ParameterError, match="--jitter"):
        twin.parse_jitter(text)


def test_bad_render_options_are_refused_in_one_line(small_dataset, room_twin, tmp_path):
    base = ["render", "--scene", room_twin, "--width", 40, "--height", 30, "--no-progress"]
    traj = ["--trajectory", small_dataset / "seq-01"]
    for extra, word in ((["--jitter", "0.2m,15deg"], "--trajectory"), ([*traj, "--jitter", "abc"], "--jitter"),
                        ([*traj, "--jitter", "0.1m,5deg", "--max-unobserved", 1.5], "--max-unobserved"),
                        ([*traj, "--copies", 0], "--copies"), ([*traj, "--scale", 2], "twin"),
                        ([*traj, "--trajectory-align"], "twin")):
        p = run_main(*base, *extra, "--out", tmp_path / "x", check=False)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1 and word in lines[0], p.stderr


def test_twin_json_of_the_wrong_shape_is_named(tmp_path):
    """TWIN.json is shape-checked like manifest.json: a field of the wrong type is named."""
    import json

    import trimesh

    from simloc.format import DatasetFormatError
    from simloc.scene.meshes import TWIN_FORMAT, read_twin_info

    mesh = tmp_path / "t.ply"
    trimesh.creation.box().export(mesh)
    (tmp_path / "t.json").write_text(json.dumps({"format": TWIN_FORMAT, "world_frame": 3, "source": {"data": "x"}}))
    with pytest.raises(DatasetFormatError, match=r"t\.json: field 'world_frame': expected a string"):
        read_twin_info(mesh)
    (tmp_path / "t.json").write_text(json.dumps({"format": TWIN_FORMAT, "world_frame": "w", "source": {"data": "x"}}))
    assert read_twin_info(mesh)["world_frame"] == "w"
