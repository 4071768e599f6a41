"""`simloc export` read back by the real clients: torch.load and numpy as ACE's and DSAC*'s loaders
call them, evo (TUM), pycolmap (COLMAP) and kapture. Poses equal ours to 1e-6, intrinsics match,
scene coordinates are the back-projection of the depth through the pose and lie on the mesh.

Two small renders of the room (80x60, 2 sequences x 3 frames), one with a registered rig and one
with the 7-Scenes rig (colour camera f = 525-equivalent, 2.6 cm and 0.67 deg from the depth camera).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
import trimesh

from simloc.commands.cli import main as simloc_main
from simloc.dataset.export.scene_coords import backproject, cell_centres
from simloc.format import read_depth_png, read_pose, read_rig
from simloc.geometry import invert_rigid
from tests.conftest import run_main

W, H = 80, 60
FORMATS = ("ace", "dsacstar", "tum", "colmap", "kapture")


def _render(root, rig):
    run_main("render", "--scene", "room", "--frames", 6, "--sequences", 2, "--test-sequences", 1, "--width", W,
            "--height", H, "--rig", rig, "--out", root, "--workers", 1, "--no-progress", "--seed", 3)
    return root


@pytest.fixture(scope="module", params=["registered", "7scenes"])
def exported(request, tmp_path_factory):
    """(dataset folder, {format: export folder}) for one rig."""
    base = tmp_path_factory.mktemp(f"export-{request.param}")
    data = _render(base / "room", request.param)
    outs = {}
    for fmt in FORMATS:
        outs[fmt] = base / fmt
        args = ["export", "--data", str(data), "--format", fmt, "--out", str(outs[fmt]), "--no-progress"]
        assert simloc_main(args) == 0
    return data, outs


@pytest.fixture(scope="module")
def room_mesh(room_built):
    g = room_built.geometry
    return trimesh.Trimesh(g.positions, g.indices, process=False)


def _frames(data):
    """[(split, sequence, index, T_world_depth)] of a render, in export order (train, then test)."""
    out = []
    for split, name in (("train", "TrainSplit.txt"), ("test", "TestSplit.txt")):
        for line in (data / name).read_text().split():
            seq = int(line.replace("sequence", ""))
            for p in sorted((data / f"seq-{seq:02d}").glob("frame-*.pose.txt")):
                out.append((split, seq, int(p.name[6:12]), read_pose(p)))
    return out


def _T_world_color(data, T_world_depth):
    return T_world_depth @ invert_rigid(np.asarray(read_rig(data).T_color_depth))


def _project(P, K, T_world_cam):
    """World points (..., 3) -> pixel positions (..., 2) with centres at u + 0.5."""
    T = invert_rigid(T_world_cam)
    X = P @ T[:3, :3].T + T[:3, 3]
    return np.stack([K.fx * X[..., 0] / X[..., 2] + K.cx, K.fy * X[..., 1] / X[..., 2] + K.cy], -1)


# ---------------------------------------------------------------- ACE / DSAC*


@pytest.mark.parametrize("fmt", ["ace", "dsacstar"])
def test_ace_layout_reads_as_their_loaders_read_it(exported, fmt):
    data, outs = exported
    rig = read_rig(data)
    frames = _frames(data)
    for split in ("train", "test"):
        d = outs[fmt] / split
        mine = [f for f in frames if f[0] == split]
        listing = {k: sorted((d / k).iterdir()) for k in ("rgb", "poses", "calibration", "init", "depth", "eye")}
        assert {len(v) for v in listing.values()} == {len(mine)}  # the loaders' count checks
        for (_, seq, idx, T_d), rgb, pose, cal, init, depth in zip(
                mine, *(listing[k] for k in ("rgb", "poses", "calibration", "init", "depth"))):
            stem = f"seq-{seq:02d}-frame-{idx:06d}"
            assert all(p.name.startswith(stem) for p in (rgb, pose, cal, init, depth))
            assert rgb.read_bytes() == (data / f"seq-{seq:02d}" / f"frame-{idx:06d}.color.png").read_bytes()
            np.testing.assert_allclose(np.loadtxt(pose), _T_world_color(data, T_d), atol=1e-6)
            k = np.loadtxt(cal)
            assert k.size == 1 and float(k) == pytest.approx(rig.color.fx, abs=1e-9)
            coords = torch.load(init, weights_only=True)
            assert coords.dtype == torch.float32 and tuple(coords.shape) == (3, -(-H // 8), -(-W // 8))
            raw = cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)
            assert raw.dtype == np.uint16 and raw.shape == (H, W) and (raw != 65535).all()  # 0 = invalid


def test_stride8_scene_coords_project_to_the_cell_centres(exported):
    """init/*.dat: the world point seen at (8 j + 4, 8 i + 4) with the exported pose and focal
    (principal point at the image centre), or at jumps the point of pixel (8 j + 4, 8 i + 4), half a
    pixel beside it; (0, 0, 0) where invalid."""
    data, outs = exported
    rig = read_rig(data)
    x, y = cell_centres(W, H)
    valid_share, exact = [], []
    for f in sorted((outs["ace"] / "train" / "init").iterdir()):
        P = torch.load(f, weights_only=True).numpy().transpose(1, 2, 0).astype(np.float64)
        T = np.loadtxt(outs["ace"] / "train" / "poses" / f.name.replace(".dat", ".pose.txt"))
        ok = np.abs(P).sum(-1) > 0
        uv = _project(P[ok], rig.color, T)
        off = uv - np.stack([x[ok], y[ok]], -1)
        at_centre = np.abs(off).max(1) < 1e-3
        beside = np.abs(off - 0.5).max(1) < 1e-3
        assert np.all(at_centre | beside)
        exact.append(at_centre.mean())
        full = np.isfinite(np.load(outs["ace"] / "train" / "scene_coords" / f.name.replace(".dat", ".npy"))[..., 0])
        valid_share.append((ok.mean(), full.mean()))
    cells, pixels = np.mean(valid_share, 0)
    assert cells > 0.8 * pixels  # the last row of cells lies half outside the 60-px image: 7/8 at most
    assert np.mean(exact) > 0.6  # at 80x60 many cells straddle an edge of the room


def test_full_scene_coords_are_the_backprojected_depth_on_the_mesh(exported, room_mesh):
    """scene_coords/*.npy: for a registered rig exactly the back-projection of depth.ideal.png through
    the colour pose; for both rigs each point projects to its pixel centre and lies on the room's mesh
    within the depth quantisation (1 mm steps; the 7-Scenes rig's registration keeps the splatted
    depth at jumps and folds, where a point may be farther)."""
    data, outs = exported
    rig = read_rig(data)
    dist = []
    for _, seq, idx, T_d in _frames(data)[:3]:
        name = f"seq-{seq:02d}-frame-{idx:06d}"
        P = np.load(outs["ace"] / "train" / "scene_coords" / f"{name}.npy")
        assert P.shape == (H, W, 3) and P.dtype == np.float32
        T = _T_world_color(data, T_d)
        ok = np.isfinite(P[..., 0])
        if rig.registered:
            ideal = read_depth_png(data / f"seq-{seq:02d}" / f"frame-{idx:06d}.depth.ideal.png")
            np.testing.assert_allclose(P, backproject(ideal, rig.color, T), atol=1e-5, equal_nan=True)
        u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        uv = _project(P[ok].astype(np.float64), rig.color, T)
        np.testing.assert_allclose(uv, np.stack([u[ok], v[ok]], -1), atol=2e-3)
        dist.append(trimesh.proximity.closest_point(room_mesh, P[ok][::3].astype(np.float64))[1])
    d = np.concatenate(dist)
    if rig.registered:
        assert np.quantile(d, 0.99) < 1e-3
    else:
        assert np.median(d) < 0.5e-3 and np.mean(d < 1e-3) > 0.85


# ---------------------------------------------------------------- TUM (evo)


def test_tum_groundtruth_reads_in_evo(exported):
    from evo.tools import file_interface

    data, outs = exported
    frames = _frames(data)
    traj = file_interface.read_tum_trajectory_file(str(outs["tum"] / "groundtruth.txt"))
    assert traj.num_poses == len(frames)
    for (_, seq, idx, T_d), T_evo, t in zip(frames, traj.poses_se3, traj.timestamps):
        np.testing.assert_allclose(T_evo, _T_world_color(data, T_d), atol=1e-6)
        assert t == pytest.approx(10000 * seq + idx / 30.0, abs=1e-6)
    rig = read_rig(data)
    for seq in {f[1] for f in frames}:
        d = outs["tum"] / f"seq-{seq:02d}"
        one = file_interface.read_tum_trajectory_file(str(d / "groundtruth.txt"))
        assert one.num_poses == len([f for f in frames if f[1] == seq])
        assoc = [line.split() for line in (d / "associations.txt").read_text().splitlines()]
        for t_rgb, rgb, t_depth, depth in assoc:
            assert t_rgb == t_depth and (d / rgb).is_file()
            raw = cv2.imread(str(d / depth), cv2.IMREAD_UNCHANGED)
            idx = round((float(t_rgb) - 10000 * seq) * 30)
            src = read_depth_png(data / f"seq-{seq:02d}" / f"frame-{idx:06d}.depth.png")
            if rig.registered:  # 5000 per metre, 0 = invalid
                np.testing.assert_allclose(raw / 5000.0, src, atol=0.5 / 5000 + 1e-6)


# ---------------------------------------------------------------- COLMAP (pycolmap)


def test_colmap_model_reads_in_pycolmap(exported):
    import pycolmap

    data, outs = exported
    rig = read_rig(data)
    frames = _frames(data)
    rec = pycolmap.Reconstruction(str(outs["colmap"] / "sparse" / "0"))
    cam = rec.cameras[1]
    assert (cam.model.name, cam.width, cam.height) == ("PINHOLE", W, H)
    np.testing.assert_allclose(cam.params, [rig.color.fx, rig.color.fy, rig.color.cx, rig.color.cy], atol=1e-9)
    by_name = {im.name: im for im in rec.images.values()}
    assert len(by_name) == len(frames)
    for _, seq, idx, T_d in frames:
        im = by_name[f"seq-{seq:02d}/frame-{idx:06d}.color.png"]
        assert (outs["colmap"] / "images" / im.name).is_file()
        T_cw = np.eye(4)
        T_cw[:3] = im.cam_from_world().matrix()
        np.testing.assert_allclose(invert_rigid(T_cw), _T_world_color(data, T_d), atol=1e-6)
    assert len(rec.points3D) == 20 * len(frames)
    for pt in list(rec.points3D.values())[::7]:
        el = pt.track.elements[0]
        im = rec.images[el.image_id]
        uv = cam.img_from_cam(im.cam_from_world() * pt.xyz)
        np.testing.assert_allclose(uv, im.points2D[el.point2D_idx].xy, atol=1e-3)
    queries = (outs["colmap"] / "queries_with_intrinsics.txt").read_text().splitlines()
    assert len(queries) == len([f for f in frames if f[0] == "test"]) and queries[0].split()[1:4] == ["PINHOLE",
                                                                                                       str(W), str(H)]


def test_render_replays_a_colmap_images_txt(exported, tmp_path):
    """`simloc render --trajectory images.txt` renders at the poses COLMAP holds (the colour camera's)."""
    data, outs = exported
    out = tmp_path / "replay"
    run_main("render", "--scene", "room", "--trajectory", outs["colmap"] / "sparse" / "0" / "images.txt",
            "--sensor", "ideal", "--width", 40, "--height", 30, "--out", out, "--workers", 1, "--no-progress")
    frames = _frames(data)
    names = sorted((f"seq-{s:02d}/frame-{i:06d}", _T_world_color(data, T)) for _, s, i, T in frames)
    got = [read_pose(p) for p in sorted((out / "seq-01").glob("frame-*.pose.txt"))]
    assert len(got) == len(names)
    for (_, T), G in zip(names, got):
        np.testing.assert_allclose(G, T, atol=1e-6)


# ---------------------------------------------------------------- kapture


def test_kapture_reads_with_depth_maps(exported):
    import kapture
    import quaternion
    from kapture.io.csv import kapture_from_dir
    from kapture.io.records import depth_map_from_file, get_depth_map_fullpath

    data, outs = exported
    rig = read_rig(data)
    frames = _frames(data)
    for split, part in (("train", "mapping"), ("test", "query")):
        kd = kapture_from_dir(str(outs["kapture"] / part))
        color, depth = kd.sensors["kinect_color"], kd.sensors["kinect_depth"]
        assert color.sensor_type == "camera" and depth.sensor_type == "depth"
        np.testing.assert_allclose([float(v) for v in color.camera_params[2:]],
                                   [rig.color.fx, rig.color.fy, rig.color.cx, rig.color.cy], atol=1e-9)
        np.testing.assert_allclose([float(v) for v in depth.camera_params[2:]],
                                   [rig.depth.fx, rig.depth.fy, rig.depth.cx, rig.depth.cy], atol=1e-9)
        per_sensor = kapture.rigs_remove(kd.trajectories, kd.rigs)
        mine = [f for f in frames if f[0] == split]
        stamps = sorted(kd.records_camera.keys())
        assert len(stamps) == len(mine)
        for ts, (_, seq, idx, T_d) in zip(stamps, mine):
            for sensor, T_expected in (("kinect_depth", T_d), ("kinect_color", _T_world_color(data, T_d))):
                T_cw = per_sensor[ts][sensor].inverse()
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = quaternion.as_rotation_matrix(T_cw.r), T_cw.t_raw
                np.testing.assert_allclose(T, T_expected, atol=1e-6)
            path = get_depth_map_fullpath(str(outs["kapture"] / part), kd.records_depth[ts]["kinect_depth"])
            np.testing.assert_array_equal(depth_map_from_file(path, (W, H)),
                                          read_depth_png(data / f"seq-{seq:02d}" / f"frame-{idx:06d}.depth.png"))
