"""Bounds that keep bad input from asking for unbounded memory or from passing silently (issue 23):
motion blur across a cut, jitter larger than the scene, TSDF grids beyond memory, twins that lost
their TWIN.json, and the count of poses --jitter could not move."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from simloc.commands.cli import main
from simloc.dataset.reconstruct import (
    BYTES_PER_VOXEL,
    ReconstructConfig,
    estimate_voxels,
    mesh_to_ply_bytes,
)
from simloc.geometry import axis_angle_to_rotation
from simloc.render import twin
from simloc.scene.build import FreeSpace
from simloc.scene.meshes import read_twin_info
from simloc.sensors import color_camera as cc
from simloc.sensors.base import FrameContext

K = np.array([[585.0, 0, 320], [0, 585, 240], [0, 0, 1]])


def _ctx(T_prev, T, fps=30.0):
    return FrameContext(K_depth=K, T_world_cam=T, T_world_cam_prev=T_prev, fps=fps)


def _pose(t=(0, 0, 0), rotvec=(0, 0, 0)):
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_rotation(np.asarray(rotvec, float))
    T[:3, 3] = t
    return T


def test_hand_held_motion_blurs_and_a_cut_does_not():
    # 1 cm and 1 deg a frame at 30 frames/s: hand-held, blurred along the motion
    v = cc.blur_vector_px(_ctx(_pose(), _pose((0.01, 0, 0), (0, np.radians(1), 0))), (480, 640, 3), 0.02, 2.0)
    assert 1.0 < np.hypot(*v) < cc.MAX_BLUR_PX
    # a 2 m jump, or a 90 deg turn, between frames is no motion of a camera: no blur
    for T in (_pose((2.0, 0, 0)), _pose(rotvec=(0, np.radians(90), 0))):
        assert not np.any(cc.blur_vector_px(_ctx(_pose(), T), (480, 640, 3), 0.02, 2.0))
    assert cc.is_cut(np.full((4, 4), np.nan), 30.0)


def test_the_blur_kernel_is_bounded_and_keeps_its_direction():
    k = cc.line_kernel(np.array([1e9, 1e9]))
    assert k.shape[0] <= 2 * (int(np.ceil(cc.MAX_BLUR_PX / 2)) + 1) + 1
    assert abs(k.sum() - 1) < 1e-5
    assert np.allclose(k, k.T, atol=1e-6)  # a diagonal streak stays diagonal
    assert cc.line_kernel(np.array([np.inf, 0.0])) is None


def test_a_long_jitter_path_is_refused_without_sampling_it():
    free = FreeSpace(origin=np.zeros(3), pitch=0.05, clearance=np.ones((20, 20, 20), np.float32))
    assert twin.path_is_free(free, np.full(3, 0.3), np.full(3, 0.5))
    assert not twin.path_is_free(free, np.full(3, 0.3), np.array([1e9, 0.3, 0.3]))  # would be 8e10 samples


def test_the_tsdf_estimate_grows_as_the_surface_blocks():
    box = (np.zeros(3), np.array([4.0, 5.0, 2.7]))
    a = estimate_voxels(ReconstructConfig("d", "o.ply", voxel_size=0.01, trunc=0.04), box)
    b = estimate_voxels(ReconstructConfig("d", "o.ply", voxel_size=0.005, trunc=0.02), box)
    assert 3.8 < b / a < 4.2  # half the voxel, the same band in voxels: 4x the blocks along the surface
    assert a * BYTES_PER_VOXEL < 2**30  # the default room fits in 1 GiB


def test_a_twin_ply_is_marked_and_still_reads_as_a_mesh(tmp_path):
    box = trimesh.creation.box((3.0, 3.0, 2.5))
    p = tmp_path / "t.ply"
    p.write_bytes(mesh_to_ply_bytes(box.vertices, box.faces, np.full((len(box.vertices), 3), 0.5)))
    m = trimesh.load(p, process=False)
    assert len(m.faces) == len(box.faces)
    with pytest.raises(Exception, match="without its t.json"):
        read_twin_info(p)
    p.with_suffix(".json").write_text(json.dumps({"format": "simloc-twin", "mesh": "t.ply", "world_frame": "w",
                                                  "source": {"data": "d"}}))
    assert read_twin_info(p)["world_frame"] == "w"
    # a plain mesh without TWIN.json is no twin
    q = tmp_path / "plain.ply"
    box.export(q)
    assert read_twin_info(q) is None


def test_jitter_says_how_many_poses_it_could_not_move(tmp_path, capsys):
    """Most draws of 2.5 m in a 0.6 m high room leave it: the count is said and recorded."""
    box = trimesh.creation.box((3.0, 3.0, 0.6))
    box.invert()
    scene = tmp_path / "low.ply"
    box.export(scene)
    traj = tmp_path / "traj"
    traj.mkdir()
    for i in range(6):
        np.savetxt(traj / f"frame-{i:06d}.pose.txt", _pose((0.05 * i, 0, 0)))
    out = tmp_path / "out"
    rc = main(["render", "--scene", str(scene), "--trajectory", str(traj), "--jitter", "2.5m,5deg", "--width", "32",
               "--height", "24", "--sensor", "ideal", "--workers", "1", "--no-progress", "--out", str(out)])
    assert rc == 0
    rec = json.loads((out / "manifest.json").read_text())["jitter_unmoved"]
    assert rec["of"] == 6 and 0 < rec["frames"] < 6, rec
    err = capsys.readouterr().err
    assert f"{rec['frames']} of 6 poses could not be moved" in err


def test_a_twin_told_to_replay_foreign_poses_says_so_and_records_it(tmp_path, capsys):
    """--foreign-trajectory lets a twin replay poses of a dataset of another world frame (item 7)."""
    box = trimesh.creation.box((3.0, 3.0, 2.5))
    box.invert()
    mesh = tmp_path / "twin.ply"
    mesh.write_bytes(mesh_to_ply_bytes(box.vertices, box.faces, np.full((len(box.vertices), 3), 0.5)))
    mesh.with_suffix(".json").write_text(json.dumps({"format": "simloc-twin", "mesh": "twin.ply",
                                                     "world_frame": "scene:room@1", "source": {"data": "room"}}))
    other = tmp_path / "chess"
    (other / "seq-01").mkdir(parents=True)
    (other / "manifest.json").write_text(json.dumps({"scene": "sim-chess", "scene_digest": "2"}))
    for i in range(2):
        np.savetxt(other / "seq-01" / f"frame-{i:06d}.pose.txt", _pose((0.01 * i, 0, 0)))
    argv = ["render", "--scene", str(mesh), "--trajectory", str(other), "--width", "32", "--height", "24",
            "--sensor", "ideal", "--workers", "1", "--no-progress", "--out", str(tmp_path / "out")]
    assert main(argv) == 2  # refused without the flag
    assert "a twin replays poses of its own world frame" in capsys.readouterr().err
    assert main([*argv, "--foreign-trajectory"]) == 0
    assert "are taken as poses in the twin's world frame 'scene:room@1'" in capsys.readouterr().err
    m = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert m["foreign_trajectory"] is True and m["world_frame"] == "scene:room@1"
    assert m["trajectory_world_frames"] == {str(other): "scene:sim-chess@2"}
