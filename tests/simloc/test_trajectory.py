"""Trajectories: rigid, smooth, handheld speeds, in free space, and test sequences revisit
the training space and viewing directions without repeating them."""

import numpy as np
import pytest

from simloc.geometry import rigidity_error
from simloc.render.trajectory import motion_stats, plan_sequence

N_SEQ, N_FRAMES = 6, 300


@pytest.fixture(scope="module")
def room_trajectories(room_built):
    return [plan_sequence(room_built, k, N_SEQ, N_FRAMES, seed=3) for k in range(N_SEQ)]


def test_poses_are_rigid(room_trajectories):
    for T in room_trajectories:
        assert max(rigidity_error(t) for t in T) < 1e-9


def test_motion_is_smooth_and_handheld_like(room_trajectories):
    for T in room_trajectories:
        s = motion_stats(T, fps=30)
        assert 0.1 <= s["speed_median"] <= 0.5
        assert s["speed_max"] < 1.0  # no jumps: under 3.3 cm per frame
        assert s["angular_median"] < 45 and s["angular_max"] < 120  # deg/s
        # acceleration stays bounded (no kinks)
        v = np.diff(T[:, :3, 3], axis=0) * 30
        assert np.max(np.linalg.norm(np.diff(v, axis=0), axis=1) * 30) < 5.0  # m/s^2


def test_cameras_stay_in_free_space(room_built, room_trajectories):
    cam = room_built.spec.camera
    for T in room_trajectories:
        c = room_built.free.clearance_at(T[:, :3, 3])
        assert c.min() >= 0.5 * cam.clearance
        # and nothing lies between consecutive positions: rays between them hit no geometry
        a, b = T[:-1, :3, 3], T[1:, :3, 3]
        d = b - a
        L = np.linalg.norm(d, axis=1)
        hits, idx, _ = room_built.collision.ray.intersects_location(a, d / L[:, None], multiple_hits=False)
        if len(idx):
            dist = np.linalg.norm(hits - a[idx], axis=1)
            assert np.all(dist > L[idx])


def test_cameras_look_at_content_within_range(room_built, room_trajectories):
    """The optical axis hits geometry at a distance in the Kinect's working range, mostly."""
    dists = []
    for T in room_trajectories:
        o, d = T[::10, :3, 3], T[::10, :3, 2]
        hits, idx, _ = room_built.collision.ray.intersects_location(o, d, multiple_hits=False)
        dists.append(np.linalg.norm(hits - o[idx], axis=1))
    dists = np.concatenate(dists)
    assert np.mean((dists > 0.8) & (dists < 4.0)) > 0.9
    assert np.min(dists) > 0.4  # never into a wall at 10 cm


def test_test_sequences_revisit_training_space_without_copying(room_trajectories):
    from simloc.render.job import test_sequence_ids

    test = set(test_sequence_ids(N_SEQ, 2))
    train = [T for k, T in enumerate(room_trajectories, 1) if k not in test]
    P = np.concatenate([T[:, :3, 3] for T in train])
    Z = np.concatenate([T[:, :3, 2] for T in train])
    for k in test:
        T = room_trajectories[k - 1]
        dist = np.linalg.norm(T[:, None, :3, 3] - P[None], axis=2)
        nearest = dist.argmin(axis=1)
        near = dist.min(axis=1)
        assert np.median(near) < 0.35  # inside the training distribution
        assert np.median(near) > 0.005  # but not a copy of a training path
        cosang = np.sum(T[:, :3, 2] * Z[nearest], axis=1)
        assert np.median(np.degrees(np.arccos(np.clip(cosang, -1, 1)))) < 35


def test_same_seed_same_trajectory_other_seed_differs(room_built):
    a = plan_sequence(room_built, 1, 4, 50, seed=11)
    b = plan_sequence(room_built, 1, 4, 50, seed=11)
    c = plan_sequence(room_built, 1, 4, 50, seed=12)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
