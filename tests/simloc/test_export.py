"""`simloc export`: the numerical core (registration of depth to colour against planes with known
depth, scene coordinates, the torch file writer, TUM and COLMAP text round trips), the output
folder (refusals in one line, folder untouched; --resume gives the bytes of a fresh export; --force),
on small box rooms written without a renderer."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from fusionloc.data.testing import write_box_dataset
from simloc.commands.cli import main
from simloc.dataset.export import exporter
from simloc.dataset.export.colmap import colmap_pose_line, read_colmap_images
from simloc.dataset.export.registration import register_depth, splat
from simloc.dataset.export.scene_coords import backproject, scene_coords_stride
from simloc.dataset.export.source import ExportSource
from simloc.dataset.export.torchfile import tensor_file_bytes, write_tensor_file
from simloc.errors import SimlocError
from simloc.format import CameraRig, PinholeIntrinsics, read_camera_json, seven_scenes_T_color_depth
from simloc.format.tum import format_tum, frame_timestamps, parse_tum
from simloc.render.trajectory_io import TrajectoryError, read_trajectory


def _rig(w=160, h=120, registered=False):
    s = w / 640
    return CameraRig(width=w, height=h, depth=PinholeIntrinsics(585 * s, 585 * s, 320 * s, 240 * s),
                     color=PinholeIntrinsics(525 * s, 525 * s, 320 * s, 240 * s),
                     T_color_depth=(np.eye(4) if registered else seven_scenes_T_color_depth()).tolist(),
                     registered=registered)


def _plane_depth(K, w, h, n, d):
    """Depth (z) of the plane n . X = d seen through the pixel centres of a camera K."""
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    r = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1)
    return d / (r @ n)


def _random_rigid(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


# ---------------------------------------------------------------- numerical core


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_registered_depth_of_a_plane_is_exact(seed):
    """A tilted plane seen by the depth camera, registered into the 7-Scenes colour camera, has the
    depth that plane has in the colour camera (analytic); the splat alone is off by up to half a pixel."""
    rng = np.random.default_rng(seed)
    rig = _rig()
    n = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), 1.0])
    n /= np.linalg.norm(n)
    d = rng.uniform(1.0, 3.0)
    depth_d = _plane_depth(rig.depth, 160, 120, n, d).astype(np.float32)
    T = seven_scenes_T_color_depth()
    n_c = T[:3, :3] @ n
    expected = _plane_depth(rig.color, 160, 120, n_c, d + n_c @ T[:3, 3])
    got = register_depth(depth_d, rig)
    ok = got > 0
    assert ok.mean() > 0.75  # the colour camera (f 525) sees more than the depth camera (f 585)
    np.testing.assert_allclose(got[ok], expected[ok], rtol=2e-6)
    nearest = splat(depth_d, rig, (120, 160))
    assert np.abs(nearest[ok] - expected[ok]).max() > 10 * np.abs(got[ok] - expected[ok]).max()


def test_registration_makes_no_flying_pixels_at_a_depth_jump():
    """Two fronto-parallel planes (1.2 m and 2.5 m) meeting at a vertical edge: every registered depth
    is one of the two, none in between."""
    rig = _rig()
    depth = np.full((120, 160), 2.5, np.float32)
    depth[:, :70] = 1.2
    got = register_depth(depth, rig)
    z = got[got > 0]
    T = seven_scenes_T_color_depth()
    near = [1.2 * T[2, 2] + T[2, 3], 2.5 * T[2, 2] + T[2, 3]]  # roughly: the planes barely tilt
    assert np.all(np.min(np.abs(z[:, None] - np.array(near)[None]), 1) < 0.03)


def test_registered_rig_leaves_depth_alone():
    depth = np.random.default_rng(0).uniform(0.5, 4, (60, 80)).astype(np.float32)
    assert register_depth(depth, _rig(80, 60, registered=True)) is not None
    np.testing.assert_array_equal(register_depth(depth, _rig(80, 60, registered=True)), depth)


def test_scene_coords_full_and_stride_agree_on_a_plane():
    """On a plane, the stride-8 point of a cell equals the back-projection at the cell centre, which
    lies on the plane (in world coordinates through the pose)."""
    rng = np.random.default_rng(4)
    K = _rig().color
    n = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    depth = _plane_depth(K, 160, 120, n, 2.0)
    depth[10:20, 30:40] = 0  # a hole
    T = _random_rigid(rng)
    full = backproject(depth, K, T)
    assert np.isnan(full[15, 35]).all() and np.isfinite(full[50, 50]).all()
    cells = scene_coords_stride(depth, K, T)
    assert cells.shape == (3, 15, 20)
    P = cells.transpose(1, 2, 0)
    ok = np.abs(P).sum(-1) > 0
    assert not ok[15 // 8, 35 // 8] and ok.mean() > 0.9
    n_w, d_w = T[:3, :3] @ n, 2.0 + (T[:3, :3] @ n) @ T[:3, 3]  # the plane in world coordinates
    np.testing.assert_allclose(P[ok] @ n_w, d_w, atol=1e-5)
    np.testing.assert_allclose(full[np.isfinite(full[..., 0])] @ n_w, d_w, atol=1e-5)


@pytest.mark.parametrize("shape", [(3, 8, 10), (7,), (2, 3, 4, 5), (0, 3)])
def test_tensor_file_is_read_by_torch_load(tmp_path, shape):
    a = np.random.default_rng(1).normal(size=shape).astype(np.float32)
    write_tensor_file(tmp_path / "x.dat", a)
    t = torch.load(tmp_path / "x.dat", weights_only=True)
    assert t.dtype == torch.float32 and tuple(t.shape) == shape
    np.testing.assert_array_equal(t.numpy(), a)
    assert tensor_file_bytes(a) == tensor_file_bytes(a.copy())  # same array, same bytes


def test_tum_text_round_trip():
    rng = np.random.default_rng(2)
    T = np.stack([_random_rigid(rng) for _ in range(20)])
    ts = frame_timestamps([1] * 10 + [2] * 10, list(range(10)) * 2, 15.0)
    assert len(set(ts)) == 20 and ts[10] == 20000.0
    t2, T2 = parse_tum(format_tum(ts, T))
    np.testing.assert_allclose(t2, ts, atol=1e-6)
    np.testing.assert_allclose(T2, T, atol=1e-8)


def test_colmap_images_txt_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(3)
    T = [_random_rigid(rng) for _ in range(4)]
    names = ["b/frame-1.png", "a/frame 0.png", "c.png", "a/frame-2.png"]
    lines = ["# comment", ""]
    for i, (Ti, name) in enumerate(zip(T, names), 1):
        lines += [colmap_pose_line(i, Ti, 1, name), "" if i % 2 else "1.5 2.5 -1 3.0 4.0 7"]
    (tmp_path / "images.txt").write_text("\n".join(lines) + "\n")
    got = read_colmap_images(tmp_path / "images.txt")
    assert [g[0] for g in got] == sorted(names)
    for name, Tg in got:
        np.testing.assert_allclose(Tg, T[names.index(name)], atol=1e-9)
    traj = read_trajectory(tmp_path / "images.txt")
    np.testing.assert_allclose(traj.T_world_cam, np.stack([g[1] for g in got]))
    (tmp_path / "bad-images.txt").write_text("1 1 0 0 0 0 0 x 1 a.png\n\n")
    with pytest.raises(TrajectoryError, match=r"bad-images.txt:1: expected 'IMAGE_ID QW"):
        read_trajectory(tmp_path / "bad-images.txt")
    (tmp_path / "zero-images.txt").write_text("1 0 0 0 0 0 0 0 1 a.png\n\n")
    with pytest.raises(SimlocError, match="non-zero quaternion"):
        read_colmap_images(tmp_path / "zero-images.txt")


# ---------------------------------------------------------------- the command and its output folder


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("exb") / "box", frames=4, seed=7)


def _snapshot(folder):
    if not folder.exists():
        return None
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}


def _refused(capsys, args, folder, *words):
    before = _snapshot(folder)
    rc = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert all(w in err[0] for w in words), err[0]
    assert _snapshot(folder) == before
    return err[0]


def test_unknown_format_is_refused_in_one_line(box, tmp_path, capsys):
    msg = _refused(capsys, ["export", "--data", str(box), "--format", "hloc", "--out", str(tmp_path / "o")],
                   tmp_path / "o", "--format 'hloc'")
    assert "ace, colmap, dsacstar, kapture, tum" in msg


def test_a_folder_holding_another_export_is_refused(box, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["export", "--data", str(box), "--format", "tum", "--out", str(out), "--no-progress"]) == 0
    _refused(capsys, ["export", "--data", str(box), "--format", "ace", "--out", str(out), "--force"], out,
             "holds a tum export", "--format ace")
    _refused(capsys, ["export", "--data", str(box), "--format", "tum", "--out", str(out)], out,
             "already holds a complete tum export", "--force")
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    _refused(capsys, ["export", "--data", str(box), "--format", "ace", "--out", str(other)], other,
             "not empty and holds no simloc export")
    _refused(capsys, ["export", "--data", str(box), "--format", "ace", "--out", str(box / "ace")], box,
             "inside the dataset")


def test_a_folder_being_written_is_refused(box, tmp_path, capsys):
    from simloc.format.lock import acquire

    out = tmp_path / "o"
    with acquire(out, "another writer"):
        rc = main(["export", "--data", str(box), "--format", "ace", "--out", str(out), "--no-progress"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and "is being written by" in err[0]
        assert [p.name for p in out.iterdir()] == [".simloc.lock"]


def test_ace_refuses_a_dataset_without_depth(box, tmp_path, capsys):
    data = tmp_path / "nodepth"
    shutil.copytree(box, data)
    for p in data.glob("seq-*/*.depth.png"):
        p.unlink()
    for fmt in ("ace", "dsacstar"):
        _refused(capsys, ["export", "--data", str(data), "--format", fmt, "--out", str(tmp_path / fmt)],
                 tmp_path / fmt, "depth image not found", f"--format {fmt} needs depth")
    # formats that do not need depth still export (kapture without depth records, colmap without points)
    assert main(["export", "--data", str(data), "--format", "colmap", "--out", str(tmp_path / "c"),
                 "--no-progress"]) == 0
    assert (tmp_path / "c" / "sparse" / "0" / "points3D.txt").read_text().count("\n") == 2  # the header only


def test_dsacstar_refuses_an_off_centre_principal_point(box, tmp_path, capsys):
    data = tmp_path / "offc"
    shutil.copytree(box, data)
    rig = read_camera_json(data / "camera.json")
    rig.color.cx += 3.0
    (data / "camera.json").write_text(json.dumps(rig.to_json()))
    _refused(capsys, ["export", "--data", str(data), "--format", "dsacstar", "--out", str(tmp_path / "d")],
             tmp_path / "d", "fx = fy and the principal point at the image centre", "--format ace")
    assert main(["export", "--data", str(data), "--format", "ace", "--out", str(tmp_path / "a"), "--no-progress"]) == 0
    K = np.loadtxt(next((tmp_path / "a" / "train" / "calibration").iterdir()))
    np.testing.assert_allclose(K, rig.color.matrix())  # ACE's loader reads the 3x3 matrix


@pytest.mark.parametrize("fmt", ["ace", "tum", "colmap", "kapture"])
def test_resume_finishes_an_interrupted_export_with_the_bytes_of_a_fresh_one(box, tmp_path, fmt):
    fresh, cut = tmp_path / "fresh", tmp_path / "cut"
    for out in (fresh, cut):
        assert main(["export", "--data", str(box), "--format", fmt, "--out", str(out), "--no-progress"]) == 0
    # interrupt `cut` as a crash would: the marker says incomplete, every other frame lacks its last
    # file (written last), and the files that describe all frames are gone
    marker = json.loads((cut / "EXPORT.json").read_text())
    (cut / "EXPORT.json").write_text(json.dumps({**marker, "complete": False}))
    ex = exporter(fmt)
    src = ExportSource(box, "all", fmt, ex.needs_depth)
    for f in src.frames[::2]:
        ex.done_path(cut, src, f).unlink()
    for p in cut.rglob("*.txt"):
        if p.parent.name not in ("poses", "calibration"):
            p.unlink()
    assert main(["export", "--data", str(box), "--format", fmt, "--out", str(cut), "--resume", "--no-progress"]) == 0
    info = json.loads((cut / "EXPORT.json").read_text())
    assert info["complete"] and info["written"] == len(src.frames[::2]) < info["frames"]
    a, b = _snapshot(fresh), _snapshot(cut)
    a.pop("EXPORT.json"), b.pop("EXPORT.json")
    assert a == b
    assert main(["export", "--data", str(box), "--format", fmt, "--out", str(cut), "--force", "--no-progress"]) == 0
    (cut / "stale").mkdir()  # --force removes what the export wrote, nothing else
    assert main(["export", "--data", str(box), "--format", fmt, "--out", str(cut), "--force", "--no-progress"]) == 0
    b = _snapshot(cut)
    b.pop("EXPORT.json"), b.pop("stale")
    assert a == b


def test_split_selects_the_frames(box, tmp_path):
    assert main(["export", "--data", str(box), "--format", "ace", "--split", "test", "--out", str(tmp_path / "t"),
                 "--no-progress"]) == 0
    assert sorted(p.name for p in (tmp_path / "t").iterdir()) == ["EXPORT.json", "test"]
    names = sorted(p.name for p in (tmp_path / "t" / "test" / "poses").iterdir())
    assert names == [f"seq-03-frame-{i:06d}.pose.txt" for i in range(4)]


def _stride_reference(depth, K, T):
    """The plain version of scene_coords_stride: interpolate_depth over the full block test at every
    cell centre, else pixel (8 j + 4, 8 i + 4)."""
    from simloc.dataset.export.scene_coords import cell_centres, interpolate_depth, plane_blocks

    h, w = depth.shape
    out = np.zeros((3, -(-h // 8), -(-w // 8)))
    inv, ok = plane_blocks(depth)
    x, y = cell_centres(w, h)
    for i in range(out.shape[1]):
        for j in range(out.shape[2]):
            z, good = interpolate_depth(inv, ok, np.array([x[i, j]]), np.array([y[i, j]]), margin=0.0)
            px, py = x[i, j], y[i, j]
            if not good[0]:
                r, c = int(y[i, j]), int(x[i, j])
                if r >= h or c >= w or depth[r, c] <= 0:
                    continue
                z, px, py = [depth[r, c]], c + 0.5, r + 0.5
            X = np.array([(px - K.cx) / K.fx * z[0], (py - K.cy) / K.fy * z[0], z[0]])
            out[:, i, j] = T[:3, :3] @ X + T[:3, 3]
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_stride_scene_coords_match_the_plain_version(seed):
    rng = np.random.default_rng(seed)
    K = _rig(80, 60).color
    n = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
    depth = _plane_depth(K, 80, 60, n, 2.0)
    depth[:, 37:] = 1.1  # a jump
    depth += rng.normal(0, 2e-3, depth.shape) * (rng.random(depth.shape) < 0.2)  # noise on some pixels
    depth[rng.random(depth.shape) < 0.05] = 0  # holes
    T = _random_rigid(rng)
    np.testing.assert_allclose(scene_coords_stride(depth, K, T), _stride_reference(depth, K, T), atol=1e-5)
