"""`simloc reconstruct`: TSDF fusion (Open3D) of a dataset into a coloured mesh in its world frame.

Box rooms come from fusionloc's analytic writer (exact depth and world-anchored colours), so
the fused surface and its colours can be checked against the true planes and texture.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from fusionloc.data.testing import _TINTS, box_planes, render_box_frame, write_box_dataset
from simloc.dataset.reconstruct import (
    ColorToDepth,
    ReconstructConfig,
    _load,
    fuse_frames,
    list_frames,
    prefetch,
    reconstruct,
)
from simloc.format import (
    CameraRig,
    PinholeIntrinsics,
    read_pose,
    read_rig,
    seven_scenes_T_color_depth,
    write_camera_json,
    write_color_png,
)
from simloc.geometry import invert_rigid
from tests.conftest import ROOT, realdata, run_cli, run_main

# kapture's 7-Scenes rig / ACE's datasets/setup_7scenes.py (LIRIS Kinect calibration), depth -> colour
PUBLISHED_D_TO_RGB = np.array([
    [9.9996518012567637e-01, 2.6765126468950343e-03, -7.9041012313000904e-03, -2.5558943178152542e-02],
    [-2.7409311281316700e-03, 9.9996302803027592e-01, -8.1504520778013286e-03, 1.0109636268061706e-04],
    [7.8819942130445332e-03, 8.1718328771890631e-03, 9.9993554558014031e-01, 2.0318321729487039e-03],
    [0, 0, 0, 1]])


def plane_distance(points: np.ndarray) -> np.ndarray:
    """Distance of (N, 3) points to the nearest wall of the box room."""
    return np.min([np.abs(points @ n - c) for n, c in box_planes()], axis=0)


def box_colour(points: np.ndarray) -> np.ndarray:
    """Colour (N, 3) of the box room at world points: the nearest wall's tint x a 0.5 m checker of the
    wall's own two axes (fusionloc's writer also counts the normal axis, whose parity then flips with
    rounding from pixel to pixel, so its images are recoloured here)."""
    dist = np.array([np.abs(points @ n - c) for n, c in box_planes()])
    wall = np.argmin(dist, axis=0)
    cells = np.floor(points * 2.0).astype(np.int64)
    cells[np.arange(len(points)), wall // 2] = 0
    checker = (cells.sum(-1) % 2) * 0.45 + 0.55
    return _TINTS[wall] * checker[:, None]


def recolour(root, K: PinholeIntrinsics, w: int, h: int, T_color_depth=None):
    """Rewrite a box dataset's colour images with `box_colour`, seen by a colour camera K at
    T_world_depth @ inv(T_color_depth)."""
    T_color_depth = np.eye(4) if T_color_depth is None else T_color_depth
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1).reshape(-1, 3)
    for f in sorted(root.glob("seq-*/*.pose.txt")):
        T = read_pose(f) @ invert_rigid(T_color_depth)
        _, depth = render_box_frame(T, PinholeIntrinsics(K.fx, K.fy, K.cx - 0.5, K.cy - 0.5), w, h)
        X = (rays * depth.reshape(-1, 1)) @ T[:3, :3].T + T[:3, 3]
        write_color_png(str(f).replace(".pose.txt", ".color.png"),
                        box_colour(X).reshape(h, w, 3).clip(0, 255).astype(np.uint8))


def load_ply(path):
    m = trimesh.load(str(path), process=False)
    return m, np.asarray(m.visual.vertex_colors)[:, :3].astype(float)


def fuse(data, out, **kw):
    return reconstruct(ReconstructConfig(data=str(data), out=str(out), progress=False, **kw))


# ---------------------------------------------------------------- the 7-Scenes rig


def test_seven_scenes_colour_from_depth_is_the_published_rigid_transform():
    """The rig used without camera.json, by --rig 7scenes and by this command is kapture's rigid
    transform, rotation included: 0.67 deg, about 6 px at f = 525 (translation alone was wrong)."""
    from simloc.render.job import RenderConfig, camera_rig

    for T in (np.asarray(CameraRig.seven_scenes_default().T_color_depth),
              np.asarray(camera_rig(RenderConfig(rig="7scenes")).T_color_depth), seven_scenes_T_color_depth()):
        np.testing.assert_allclose(T, PUBLISHED_D_TO_RGB, atol=1e-15)
    R = PUBLISHED_D_TO_RGB[:3, :3]
    angle = np.degrees(np.arccos((np.trace(R) - 1) / 2))
    assert angle == pytest.approx(0.669, abs=0.002)
    assert np.linalg.norm(PUBLISHED_D_TO_RGB[:3, 3]) == pytest.approx(0.02564, abs=1e-4)
    # at 2 m on the optical axis the rotation moves the colour pixel by about 6 px at f = 525
    X = np.array([0.0, 0.0, 2.0])
    with_rot = R @ X + PUBLISHED_D_TO_RGB[:3, 3]
    no_rot = X + PUBLISHED_D_TO_RGB[:3, 3]
    shift = 525 * np.linalg.norm(with_rot[:2] / with_rot[2] - no_rot[:2] / no_rot[2])
    assert 5.0 < shift < 7.0


# ---------------------------------------------------------------- fusion


@pytest.fixture(scope="module")
def box_twin(tmp_path_factory):
    root = write_box_dataset(tmp_path_factory.mktemp("box") / "box", train_sequences=1, test_sequences=1,
                             frames=30, width=160, height=120, seed=3)
    recolour(root, PinholeIntrinsics(146.25, 146.25, 80.0, 60.0), 160, 120)
    info = fuse(root, root.parent / "twin.ply", max_triangles=0)
    return root, root.parent / "twin.ply", info


def test_fusion_lies_on_the_true_surfaces_with_their_colours(box_twin):
    root, ply, info = box_twin
    mesh, col = load_ply(ply)
    assert len(mesh.faces) > 10_000 and info["triangles"] == len(mesh.faces)
    d = plane_distance(mesh.vertices)
    assert np.median(d) < 0.01  # issue 13: within 1 cm (median) of the true surfaces
    assert np.percentile(d, 95) < 0.02
    # colours of the surface are the room's own, away from checker edges where fusion blends them
    edge = np.abs(mesh.vertices * 2.0 - np.rint(mesh.vertices * 2.0))  # checker cells are 0.5 m
    axis = np.argmin([np.abs(mesh.vertices @ n - c) for n, c in box_planes()], axis=0) // 2  # the wall's normal
    edge[np.arange(len(edge)), axis] = 1.0
    inner = np.all(edge > 0.1, axis=1)
    assert inner.mean() > 0.3
    err = np.abs(col - box_colour(mesh.vertices)).max(axis=1)
    assert np.median(err[inner]) < 8
    # TWIN.json: source, world frame, bounds
    tj = json.loads(ply.with_suffix(".json").read_text())
    assert tj == json.loads(json.dumps(info))
    assert tj["format"] == "simloc-twin" and tj["source"]["split"] == "train" and tj["source"]["sequences"] == [1]
    assert tj["frames_used"] == 30 and tj["world_frame"] == "folder:box"
    np.testing.assert_allclose(tj["bounds"], [mesh.vertices.min(0), mesh.vertices.max(0)], atol=1e-5)


def test_volume_units_of_8_voxels_fuse_the_same_surfaces(box_twin):
    """fuse_frames' volume_unit_resolution (benchmarks/reconstruct.py --parts stride measures 8 against
    simloc's 16): the surfaces stay on the true walls and within a voxel of the default's."""
    root, _, _ = box_twin
    rig = read_rig(root)
    to_depth = None if rig.registered else ColorToDepth(rig, rig.width, rig.height)
    frames = [_load(r, read_pose(r.pose_path), rig, to_depth) for r in list_frames(root, "train", 1)[:12]]
    verts = {}
    for unit in (16, 8):
        mesh, n = fuse_frames(frames, rig, 0.02, 0.08, 4.0, registered=True, volume_unit_resolution=unit)
        verts[unit] = np.asarray(mesh.vertices)
        assert n == len(frames) and len(verts[unit]) > 1000
        assert np.median(plane_distance(verts[unit])) < 0.01
    gap, _ = cKDTree(verts[16]).query(verts[8])
    assert np.percentile(gap, 99) < 0.02, np.percentile(gap, 99)


def test_decimation_keeps_surfaces_within_a_voxel(box_twin, tmp_path):
    root, ply, info = box_twin
    budget = info["fused_triangles"] // 5
    small = fuse(root, tmp_path / "small.ply", max_triangles=budget)
    assert small["triangles"] <= budget and small["fused_triangles"] == info["fused_triangles"]
    m_small, _ = load_ply(tmp_path / "small.ply")
    m_full, _ = load_ply(ply)
    pts, _ = trimesh.sample.sample_surface(m_small, 20000, seed=0)
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    full = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(m_full.vertices),
                                     o3d.utility.Vector3iVector(m_full.faces))
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(full))
    dist = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    assert np.percentile(dist, 99) < 0.01  # less than a voxel (1 cm) from the undecimated surface


def test_colour_camera_is_used_through_T_color_depth(tmp_path):
    """An unregistered rig (colour camera rotated and shifted, other focal length): the fused colours
    are the room's only when camera.json's T_color_depth is applied."""
    w, h = 160, 120
    depth_K = PinholeIntrinsics(146.25, 146.25, 80.0, 60.0)
    color_K = PinholeIntrinsics(120.0, 120.0, 78.0, 61.0)
    T_cd = np.eye(4)
    T_cd[:3, :3] = trimesh.transformations.rotation_matrix(np.radians(4.0), [0.3, 1.0, 0.2])[:3, :3]
    T_cd[:3, 3] = [-0.12, 0.01, 0.02]
    root = write_box_dataset(tmp_path / "rig", train_sequences=1, test_sequences=1, frames=20, width=w, height=h)
    recolour(root, color_K, w, h, T_cd)
    rig = CameraRig(width=w, height=h, depth=depth_K, color=color_K, T_color_depth=T_cd.tolist(), registered=False)
    errs = {}
    for name, r in (("rig", rig), ("ignored", CameraRig(width=w, height=h, depth=depth_K, color=depth_K))):
        write_camera_json(root / "camera.json", r)
        fuse(root, tmp_path / f"{name}.ply", max_triangles=0)
        m, col = load_ply(tmp_path / f"{name}.ply")
        errs[name] = np.median(np.abs(col - box_colour(m.vertices)).max(axis=1))
    assert errs["rig"] < 15 and errs["ignored"] > 2 * errs["rig"]


def test_prefetch_keeps_order_and_runs_a_bounded_way_ahead():
    """reconstruct's loader: frames come back in order, and no more than `ahead` (+ the one being
    handed over) are decoded before the fusion takes them (Executor.map would decode them all)."""
    from concurrent.futures import ThreadPoolExecutor

    started, taken = [], []

    def work(i):
        started.append(i)
        return i * i

    with ThreadPoolExecutor(2) as pool:
        for k, v in enumerate(prefetch(pool, work, range(40), ahead=3)):
            assert v == k * k
            taken.append(k)
            assert len(started) <= len(taken) + 3
    assert taken == list(range(40))


def test_a_corrupt_frame_in_the_middle_stops_fusion_naming_the_file(tmp_path):
    """Frames are decoded in loader threads ahead of fusion: a frame that cannot be decoded, in the
    middle of the split, ends the job with the DatasetFormatError that names it, and no mesh is written."""
    from simloc.format import DatasetFormatError

    root = write_box_dataset(tmp_path / "box", train_sequences=1, test_sequences=1, frames=12, width=40, height=30)
    bad = root / "seq-01" / "frame-000007.depth.png"
    bad.write_bytes(bad.read_bytes()[:40])
    out = tmp_path / "t.ply"
    with pytest.raises(DatasetFormatError, match="frame-000007.depth.png"):
        reconstruct(ReconstructConfig(data=str(root), out=str(out), progress=False))
    assert not out.exists() and not list(tmp_path.glob(".t.ply.*"))


def test_colour_to_depth_is_identity_for_a_registered_rig():
    rig = CameraRig(width=8, height=6)
    d = np.ones((6, 8), np.float32)
    c = np.zeros((6, 8, 3), np.uint8)
    d2, c2 = ColorToDepth(rig, 8, 6)(d, c)
    assert d2 is d and c2 is c


def test_colour_to_depth_leaves_pixels_without_depth_out_quietly_when_the_cameras_share_a_depth_plane():
    """T_color_depth with no z translation puts a pixel without depth at colour-camera depth 0: it
    is left out (depth 0) without a numpy warning; pixels with depth that the colour camera sees keep it."""
    import warnings

    T = np.eye(4)
    T[0, 3] = 0.025
    rig = CameraRig(width=64, height=48, T_color_depth=T.tolist(), registered=False)
    d = np.full((48, 64), 1.5, np.float32)
    d[:10] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d2, _ = ColorToDepth(rig, 64, 48)(d, np.zeros((48, 64, 3), np.uint8))
    assert np.all(d2[:10] == 0.0)
    kept = d2[10:] > 0
    assert kept.mean() > 0.5 and np.all(d2[10:][kept] == 1.5)  # depth kept as it was where the colour sees it


def test_real_7scenes_layout_and_quirks(tmp_path):
    """CRLF split files, tab-separated poses with 3-digit exponents, depth invalid as 0 and 65535, no
    camera.json (the real rig: depth f = 585, colour f = 525, T_color_depth with rotation)."""
    root = write_box_dataset(tmp_path / "chess", train_sequences=1, test_sequences=1, frames=4, width=640,
                             height=480, quirks=True, write_camera=False)
    assert b"\r\n" in (root / "TrainSplit.txt").read_bytes()
    p = run_cli("reconstruct", "--data", root, "--out", tmp_path / "chess.ply", "--voxel-size", 0.02,
                "--trunc", 0.08, "--no-progress")
    assert "world frame folder:chess" in p.stdout
    tj = json.loads((tmp_path / "chess.json").read_text())
    assert tj["colour"].startswith("colour camera") and tj["camera"]["color"]["fx"] == 525.0
    m, _ = load_ply(tmp_path / "chess.ply")
    assert np.median(plane_distance(m.vertices)) < 0.01


def test_real_frames_with_poses(tmp_path):
    """Opt-in (SIMLOC_REALDATA): two real Structure Sensor frames (BundleFusion office3) with their poses."""
    src = realdata("bundlefusion-structure")
    root = tmp_path / "office3"
    seq = root / "seq-01"
    seq.mkdir(parents=True)
    for f in sorted(src.glob("frame-*")):
        os.symlink(f, seq / f.name)
    (root / "TrainSplit.txt").write_bytes(b"sequence1\r\n")
    write_camera_json(root / "camera.json", CameraRig(depth=PinholeIntrinsics(583.0, 583.0, 320.0, 240.0),
                                                      color=PinholeIntrinsics(583.0, 583.0, 320.0, 240.0)))
    info = fuse(root, tmp_path / "office3.ply", voxel_size=0.02, trunc=0.08)
    assert info["frames_with_depth"] == 2 and info["triangles"] > 5000


# ---------------------------------------------------------------- bad input


def _one_line_error(p, *words):
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "error:" in lines[0], p.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_bad_inputs_are_refused_in_one_line(tmp_path):
    root = write_box_dataset(tmp_path / "box", train_sequences=1, test_sequences=1, frames=3, width=40, height=30)
    out = tmp_path / "t.ply"
    _one_line_error(run_main("reconstruct", "--data", tmp_path / "nope", "--out", out, check=False), "nope")
    _one_line_error(run_main("reconstruct", "--data", root, "--out", tmp_path / "t.obj", check=False), ".ply")
    _one_line_error(run_main("reconstruct", "--data", root, "--out", out, "--voxel-size", -1, check=False),
                    "--voxel-size")
    _one_line_error(run_main("reconstruct", "--data", root, "--out", out, "--every", 0, check=False), "--every")
    _one_line_error(run_main("reconstruct", "--data", root, "--out", out, "--trunc", 0.01, check=False), "--trunc")
    # an existing output is kept unless --force
    out.write_bytes(b"keep")
    _one_line_error(run_main("reconstruct", "--data", root, "--out", out, check=False), "--force")
    assert out.read_bytes() == b"keep"
    out.unlink()
    # a pose that is not rigid
    pose = root / "seq-01" / "frame-000001.pose.txt"
    good = pose.read_text()
    pose.write_text(good.replace("\t", " ").replace(" \n", "\n").replace("1.0000000000e+00", "2.0", 1))
    _one_line_error(run_main("reconstruct", "--data", root, "--out", out, check=False), "frame-000001.pose.txt")
    pose.write_text(good)
    # no frames in the split
    (root / "TrainSplit.txt").write_text("sequence7\n")
    _one_line_error(run_main("reconstruct", "--data", root, "--out", out, check=False), "seq-07")
    (root / "TrainSplit.txt").write_text("sequence1\n")
    # every depth pixel invalid (fusion runs, and with it Open3D: in its own process)
    from simloc.format import write_depth_png

    for f in (root / "seq-01").glob("*.depth.png"):
        write_depth_png(f, np.zeros((30, 40), np.float32))
    _one_line_error(run_cli("reconstruct", "--data", root, "--out", out, "--no-progress", check=False), "invalid")
    assert not out.exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes everywhere")
def test_unwritable_output_is_refused_before_fusing(tmp_path):
    root = write_box_dataset(tmp_path / "box", train_sequences=1, test_sequences=1, frames=2, width=40, height=30)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        _one_line_error(run_cli("reconstruct", "--data", root, "--out", ro / "t.ply", check=False), "not writable")
    finally:
        ro.chmod(0o700)


# ---------------------------------------------------------------- Open3D beside torch and OSMesa


@pytest.mark.parametrize("order", ["torch,open3d,gl", "gl,open3d", "open3d,gl,torch"])
def test_open3d_runs_beside_pyrender_and_torch_in_one_process(order):
    """Fusion (Open3D) and rendering (pyrender on OSMesa) both work in one process, with torch
    imported before or after (the one order rule stays: torch before OpenGL, as triton's LLVM and
    Mesa's llvmpipe clash)."""
    code = f"""
import numpy as np
for step in {order.split(",")!r}:
    if step == "torch":
        import torch
        assert float(torch.ones(3).sum()) == 3.0
    elif step == "open3d":
        from simloc.dataset.reconstruct import fuse_frames
        from simloc.format import CameraRig, PinholeIntrinsics
        K = PinholeIntrinsics(58, 58, 32, 24)
        rig = CameraRig(width=64, height=48, depth=K, color=K)
        mesh, n = fuse_frames([(np.full((48, 64), 2.0, np.float32), np.full((48, 64, 3), 99, np.uint8), np.eye(4))],
                              rig, 0.02, 0.08, 4.0)
        assert n == 1 and len(mesh.triangles) > 100, len(mesh.triangles)
    else:
        from simloc.scene.build import build_scene
        from simloc.scene.library import resolve_scene
        from simloc.render.renderer import Renderer
        from simloc.geometry import look_at
        r = Renderer(build_scene(resolve_scene("room")).geometry, 64, 48)
        T = look_at(np.array([2.0, 2.0, 1.4]), np.array([0.0, 0.0, 1.0]))
        _, d, _ = r.render(T, np.array([[58, 0, 32], [0, 58, 24], [0, 0, 1.0]]))
        assert (d > 0).mean() > 0.9
        r.close()
print("ok")
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0 and "ok" in p.stdout.splitlines(), p.stderr[-2000:]


@pytest.mark.parametrize("busy,given,expected", [(1.2, {}, "PASSIVE"), (0.1, {}, None),
                                                 (1.2, {"GOMP_SPINCOUNT": "5"}, None),
                                                 (0.1, {"OMP_WAIT_POLICY": "ACTIVE"}, "ACTIVE")])
def test_idle_openmp_threads_sleep_only_when_other_processes_keep_a_core_busy(busy, given, expected, monkeypatch):
    """simloc reconstruct's wait policy: PASSIVE when other processes keep >= BUSY_CORES cores busy as
    Open3D loads (spinning threads collapsed fusion there), OpenMP's default otherwise; a user's
    OMP_WAIT_POLICY or GOMP_SPINCOUNT is never touched. (The decision, in this process, with OpenMP
    taken as not loaded yet; the next test runs it where it is not.)"""
    import simloc.dataset.reconstruct as r

    for k in r.OMP_VARIABLES:
        monkeypatch.delenv(k, raising=False)
    for k, v in given.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setattr(r, "busy_cores", lambda: busy)
    monkeypatch.setattr(r, "_gomp_loaded", lambda: False)
    r.import_open3d()
    assert os.environ.get("OMP_WAIT_POLICY") == expected
    assert {k: os.environ[k] for k in given} == given


def test_the_wait_policy_is_in_the_environment_before_openmp_loads():
    """In a fresh process: libgomp is not loaded before Open3D, PASSIVE is set under load, and once
    libgomp has loaded (it reads its settings then) a later call changes nothing."""
    code = """
import os
import simloc.dataset.reconstruct as r
assert not r._gomp_loaded()
r.busy_cores = lambda: 1.2
r.import_open3d()
assert r._gomp_loaded()
first = os.environ.get("OMP_WAIT_POLICY")
del os.environ["OMP_WAIT_POLICY"]
r.import_open3d()
print(first, os.environ.get("OMP_WAIT_POLICY"))
"""
    from simloc.dataset.reconstruct import OMP_VARIABLES

    env = {k: v for k, v in os.environ.items() if k not in OMP_VARIABLES}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env={**env, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "PASSIVE None"


def test_busy_cores_sees_a_busy_loop():
    from simloc.dataset.reconstruct import busy_cores

    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)
        b = busy_cores(0.5)
    finally:
        hog.kill()
        hog.wait()
    assert b is not None and 0.5 <= b <= (os.cpu_count() or 1) + 1e-6
