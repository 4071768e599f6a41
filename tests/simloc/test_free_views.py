"""Views over a twin's free space (`simloc render --scene TWIN.ply --poses free-space --frames N`):
the pose distance the project uses, the planner's parts on known geometry, and a render that keeps
its promises (clearance, camera volume, unobserved share, stills, training only, test poses unread)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh

from simloc.dataset.reconstruct import ReconstructConfig, reconstruct
from simloc.format import read_depth_png, read_pose, read_split
from simloc.geometry import axis_angle_to_rotation, look_at
from simloc.render import free_views as fv
from tests.conftest import run_main


def _pose(t, R=None):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.eye(3) if R is None else R, t
    return T


def test_pose_distance_is_metres_plus_one_metre_per_30_degrees():
    a = _pose([0, 0, 0])
    b = _pose([1.0, 0, 0])  # 1 m, same direction
    c = _pose([0, 0, 0], axis_angle_to_rotation(np.radians([30.0, 0, 0])))  # view direction turned by 30 deg
    d = _pose([0, 2.0, 0], axis_angle_to_rotation(np.radians([0, 0, 45.0])))  # roll only: same view direction
    D = fv.pose_distance(np.stack([a, b, c, d]), np.stack([a, b, c, d]))
    np.testing.assert_allclose(D, D.T, atol=1e-12)
    np.testing.assert_allclose(D[0, 1:], [1.0, 1.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(D[1, 2], np.sqrt(1.0) + 1.0, atol=1e-9)
    np.testing.assert_allclose(fv.nearest_pose_distance(np.stack([b, c]), np.stack([a, d])), [1.0, 1.0], atol=1e-9)


def test_up_is_recovered_from_hand_held_cameras():
    rng = np.random.default_rng(3)
    up = np.array([0.3, -0.2, 0.9])
    up /= np.linalg.norm(up)
    Ts = []
    for _ in range(60):
        yaw = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(yaw), np.sin(yaw), rng.uniform(-0.3, 0.1)])
        T_z = look_at(np.zeros(3), d, up=(0, 0, 1), roll=np.radians(rng.uniform(-3, 3)))
        Ts.append(T_z)
    R_world = trimesh.geometry.align_vectors([0, 0, 1], up)[:3, :3]  # the same cameras in a tilted world
    T = np.stack([_pose(R_world @ t[:3, 3], R_world @ t[:3, :3]) for t in Ts])
    assert np.degrees(np.arccos(fv.up_direction(T) @ up)) < 1.0
    vol = fv.view_volume(T)
    assert vol.elevation_deg[0] > -20 and vol.elevation_deg[1] < 8  # atan(0.3), atan(0.1) plus roll
    assert np.all(np.abs(np.degrees(vol.rolls)) < 3.5)


def test_seen_free_is_the_space_in_front_of_the_measured_surface():
    K = np.array([[50.0, 0, 20], [0, 50.0, 15], [0, 0, 1]])
    depth = np.full((30, 40), 2.0)
    depth[:, :5] = 0  # no measurement in the left columns
    view = (np.eye(4), depth, K)
    pts = np.array([[0, 0, 1.0], [0, 0, 1.9], [0, 0, 2.5], [0, 0, -1.0], [-0.39 * 1.0, 0, 1.0], [5.0, 0, 1.0]])
    np.testing.assert_array_equal(fv.seen_free(pts, [view], margin=0.05),
                                  [True, True, False, False, False, False])


def test_farthest_point_order_spreads_points():
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 1, (400, 3))
    order = list(fv.farthest_point_order(P, np.random.default_rng(1)))
    assert sorted(order) == list(range(400))  # each point once

    def spread(idx):
        D = np.linalg.norm(P[idx][:, None] - P[idx][None], axis=2) + np.eye(len(idx)) * 9
        return D.min()

    randoms = [spread(rng.permutation(400)[:20]) for _ in range(50)]
    assert spread(order[:20]) > max(randoms)


def test_nearest_walk_visits_each_pose_once():
    T = np.stack([_pose([x, 0, 0]) for x in (0.0, 3.0, 1.0, 2.0)])
    np.testing.assert_array_equal(fv.nearest_walk(T), [0, 2, 3, 1])
    sizes = fv.sequence_sizes(2500)
    assert sizes == [834, 833, 833] and sum(len(s) for s in fv.split_sequences(np.tile(T, (625, 1, 1)))) == 2500


@pytest.fixture(scope="module")
def twin_without_test_poses(small_dataset, tmp_path_factory):
    """A twin of a copy of the small room whose test sequence's pose files are garbage: a planner that
    read them would fail."""
    root = tmp_path_factory.mktemp("fs")
    data = root / "room"
    shutil.copytree(small_dataset, data)
    for s in read_split(data / "TestSplit.txt"):
        for p in (data / f"seq-{s:02d}").glob("*.pose.txt"):
            p.write_text("not a pose\n")
    twin = root / "twin.ply"
    reconstruct(ReconstructConfig(data=str(data), out=str(twin), progress=False))
    return data, twin


def test_free_space_views_keep_their_promises(twin_without_test_poses, tmp_path):
    data, twin = twin_without_test_poses
    out = tmp_path / "views"
    run_main("render", "--scene", twin, "--poses", "free-space", "--frames", 16, "--sensor", "ideal",
            "--width", 80, "--height", 60, "--clearance", 0.3, "--max-unobserved", 0.2, "--seed", 4,
            "--out", out, "--workers", 1, "--no-progress")
    m = json.loads((out / "manifest.json").read_text())
    assert m["poses"] == "free-space" and m["train_sequences"] == [1] and m["test_sequences"] == []
    assert m["free_space"]["views"] == 16 and (out / "free-space.png").stat().st_size > 0
    recorded = np.concatenate([np.stack([read_pose(p) for p in sorted((data / f"seq-{s:02d}").glob("*.pose.txt"))])
                               for s in read_split(data / "TrainSplit.txt")])
    vol = fv.view_volume(recorded)
    mesh = trimesh.load(twin, process=False)
    poses = sorted((out / "seq-01").glob("*.pose.txt"))
    T = np.stack([read_pose(p) for p in poses])
    assert np.all(vol.contains(T[:, :3, 3], pad=1e-6))  # heights within the recorded range
    _, dist, _ = trimesh.proximity.closest_point(mesh, T[:, :3, 3])
    assert dist.min() >= 0.3 - 0.05  # --clearance, on the planner's 5 cm grid
    for p in poses:
        d = read_depth_png(str(p)[: -len(".pose.txt")] + ".depth.ideal.png")
        assert np.mean(d == 0) <= 0.2 + 0.02  # --max-unobserved (checked at 80 px, written at 80 px)
    D = fv.pose_distance(T, T) + np.eye(len(T)) * 99
    assert D.min() > 0.01  # distinct views
    again = tmp_path / "again"
    # with two workers the planner runs in a spawned render process (with one, in this one); the 16
    # frames are one chunk, so they still render here
    run_main("render", "--scene", twin, "--poses", "free-space", "--frames", 16, "--sensor", "ideal",
            "--width", 80, "--height", 60, "--clearance", 0.3, "--seed", 4, "--out", again, "--workers", 2,
            "--no-progress")
    for p in poses:  # seeded: the same poses again, wherever they were planned
        np.testing.assert_array_equal(read_pose(p), read_pose(again / "seq-01" / p.name))


def test_bad_free_space_requests_are_refused_in_one_line(twin_without_test_poses, tmp_path):
    data, twin = twin_without_test_poses
    for args, words in (
        (("--scene", "room", "--frames", 4), "not a digital twin"),
        (("--scene", twin), "needs --frames"),
        (("--scene", twin, "--frames", 4, "--trajectory", data / "seq-01"), "--trajectory"),
        (("--scene", twin, "--frames", 4, "--max-unobserved", 2), "--max-unobserved"),
    ):
        p = run_main("render", "--poses", "free-space", *args, "--width", 80, "--height", 60, "--out",
                    tmp_path / "x", "--no-progress", check=False)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and words in p.stderr, p.stderr
        assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("stills", [True, False])
def test_free_space_views_are_stills_for_the_colour_model(stills, tmp_path):
    """With --poses free-space every frame's previous pose is the frame's own (no motion blur between
    views far apart); other renders keep the recorded previous pose."""
    from simloc.format import CameraRig
    from simloc.render import job
    from simloc.sensors import get_sensor
    from simloc.sensors.scale import sensor_scale

    seen = []

    class Renderer:
        def render(self, T, K):
            return np.zeros((12, 16, 3), np.uint8), np.full((12, 16), 2.0, np.float32), np.zeros((12, 16), np.uint8)

    class Sensor:
        def depth(self, d, ctx, rng):
            seen.append(ctx.T_world_cam_prev.copy())
            return d

        def color(self, rgb, ctx, rng):
            return rgb

    rig = CameraRig(width=16, height=12)
    job._W.update(renderer=Renderer(), sensor=Sensor(), scale=sensor_scale(get_sensor("ideal"), 16, 12), seed=0,
                  rig=rig, out=tmp_path, fps=30.0, K_depth=rig.depth.matrix(), K_color=rig.depth.matrix(),
                  T_depth_color=np.eye(4), views={"stills": stills, "twin": False})
    (tmp_path / "seq-01").mkdir()
    poses = [_pose([0.5 * k, 0, 0]) for k in range(3)]
    try:
        assert job._render_chunk((1, 0, poses, poses[0]))[0] == 3  # (frames, poses not moved)
    finally:
        job._W.clear()
    want = poses if stills else [poses[0], poses[0], poses[1]]
    for got, T in zip(seen, want):
        np.testing.assert_array_equal(got, T)
