"""Opt-in (SIMLOC_REALDATA): the real 7-Scenes recording (`7scenes-redkitchen-700`, JPEG colour from
the f = 525 camera, depth from the f = 585 camera, no camera.json, CRLF splits) exports in every
format, and the clients read it back: the colour camera's poses through the published rig, depth
registered to it. Every 20th of the first 200 frames of each sequence (10 + 10, its files linked as they are) keeps
the test to about a minute.

Its rotations are orthonormal only to about 3e-4 (DESIGN.md section 8): formats that store
quaternions hold the nearest rotation, so those poses are compared to 1e-3."""

from __future__ import annotations

import numpy as np
import pytest

from simloc.commands.cli import main
from simloc.format import read_depth_png, read_pose, read_rig
from simloc.geometry import invert_rigid
from tests.conftest import realdata

FORMATS = ("ace", "dsacstar", "tum", "colmap", "kapture")


N = 10  # frames per sequence: every 20th of the first 200 of each, linked from the recording


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    real = realdata("7scenes-redkitchen-700")
    base = tmp_path_factory.mktemp("export-real")
    data = base / "redkitchen"
    for split in ("TrainSplit.txt", "TestSplit.txt"):
        (data).mkdir(exist_ok=True)
        (data / split).write_bytes((real / split).read_bytes())  # CRLF as in the release
    for seq in ("seq-01", "seq-02"):
        (data / seq).mkdir()
        for k, pose in enumerate(sorted((real / seq).glob("frame-*.pose.txt"))[::20][:N]):
            for src in pose.parent.glob(pose.name.replace(".pose.txt", ".*")):
                (data / seq / src.name.replace(pose.name[:12], f"frame-{k:06d}")).symlink_to(src)
    for fmt in FORMATS:
        assert main(["export", "--data", str(data), "--format", fmt, "--split", "test", "--out", str(base / fmt),
                     "--no-progress"]) == 0
    return data, base


def _test_frames(data):
    return [(p, read_pose(p)) for p in sorted((data / "seq-02").glob("frame-*.pose.txt"))]


def test_real_recording_ace_export(exported):
    import torch

    data, base = exported
    rig = read_rig(data)
    assert not rig.registered and rig.color.fx == 525.0
    T_dc = invert_rigid(np.asarray(rig.T_color_depth))
    frames = _test_frames(data)
    poses = sorted((base / "ace" / "test" / "poses").iterdir())
    assert len(poses) == len(frames) == N
    assert sorted((base / "ace" / "test" / "rgb").iterdir())[0].name == "seq-02-frame-000000.color.jpg"
    for (p, T), q in list(zip(frames, poses))[::4]:
        np.testing.assert_allclose(np.loadtxt(q), T @ T_dc, atol=1e-6)
        raw = read_depth_png(p.with_name(p.name.replace("pose.txt", "depth.png")))
        reg = read_depth_png(base / "ace" / "test" / "depth" / q.name.replace("pose.txt", "depth.png"))
        # the colour camera (f 525) sees more than the depth camera (f 585): (525/585)^2 = 0.81 of its
        # pixels lie inside the depth camera's view
        assert reg.shape == (480, 640) and (reg > 0).mean() > 0.7 * (raw > 0).mean()
        P = torch.load(base / "ace" / "test" / "init" / q.name.replace(".pose.txt", ".dat"), weights_only=True)
        assert tuple(P.shape) == (3, 60, 80) and (P.abs().sum(0) > 0).float().mean() > 0.7 * (raw > 0).mean()
        S = np.load(base / "ace" / "test" / "scene_coords" / q.name.replace(".pose.txt", ".npy"))
        ok = np.isfinite(S[..., 0])
        Tc = np.linalg.inv(T @ T_dc)  # a general inverse: these rotations are orthonormal only to 3e-4
        X = S[ok] @ Tc[:3, :3].T + Tc[:3, 3]
        np.testing.assert_allclose(X[:, 2], reg[ok], atol=5.1e-4)  # the registered depth (its PNG: 1 mm steps)


def test_real_recording_clients(exported):
    import pycolmap
    from evo.tools import file_interface
    from kapture.io.csv import kapture_from_dir

    data, base = exported
    rig = read_rig(data)
    T_dc = invert_rigid(np.asarray(rig.T_color_depth))
    frames = _test_frames(data)
    traj = file_interface.read_tum_trajectory_file(str(base / "tum" / "groundtruth.txt"))
    assert traj.num_poses == N
    for (_, T), T_evo in zip(frames, traj.poses_se3):
        np.testing.assert_allclose(T_evo[:3, 3], (T @ T_dc)[:3, 3], atol=1e-6)
        np.testing.assert_allclose(T_evo[:3, :3], (T @ T_dc)[:3, :3], atol=1e-3)
    rec = pycolmap.Reconstruction(str(base / "colmap" / "sparse" / "0"))
    assert len(rec.images) == N and len(rec.points3D) == N * 20
    np.testing.assert_allclose(rec.cameras[1].params, [525, 525, 320, 240])
    kd = kapture_from_dir(str(base / "kapture" / "query"))
    assert len(kd.records_depth) == N and len(kd.trajectories) == N
    assert kd.sensors["kinect_depth"].camera_params[2:] == [585.0, 585.0, 320.0, 240.0]
