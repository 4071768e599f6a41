"""Pseudo-LiDAR back-projection, depth registration, transforms, qlog/qexp and metrics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fusionloc.data.pointcloud import (
    FewPointsError,
    SamplingConfig,
    depth_to_points,
    register_depth_to_color,
    sample_points,
)
from fusionloc.data.poses import PoseNormalization, pose_to_tq, qexp, qlog, tq_to_pose
from fusionloc.data.testing import render_box_frame
from fusionloc.data.transforms import ImageConfig, jet_depth, prepare_depth_image, prepare_image
from fusionloc.evaluation.metrics import rotation_error_deg, summarize_errors, translation_error
from simloc.format import CameraRig, PinholeIntrinsics
from simloc.geometry import axis_angle_to_rotation, quaternion_to_rotation, rotation_to_quaternion

K = PinholeIntrinsics(585.0 / 4, 585.0 / 4, 80.0, 60.0)  # 160 x 120


def _plane_depth(n_cam, dist, w=160, h=120, intr=K):
    """Analytic depth of the plane n . X = dist seen by a pinhole camera."""
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1)
    z = dist / (rays @ n_cam)
    return np.where(z > 0, z, 0).astype(np.float32)


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0])
def test_plane_backprojects_to_plane(tilt_deg):
    a = np.radians(tilt_deg)
    n = np.array([np.sin(a), 0.0, np.cos(a)])  # plane normal in the camera frame
    depth = _plane_depth(n, 2.0)
    depth[:10, :10] = 0  # invalid pixels are dropped
    pts = depth_to_points(depth, K)
    assert pts.shape == (160 * 120 - 100, 3) and pts.dtype == np.float32
    np.testing.assert_allclose(pts @ n, 2.0, atol=1e-4)  # every point on the plane
    centred = pts - pts.mean(0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
    assert abs(abs(normal @ n) - 1) < 1e-6
    # pixel (cx, cy) maps to the optical axis at the plane's depth there
    u, v = int(K.cx), int(K.cy)
    np.testing.assert_allclose(depth_to_points(depth[v : v + 1, u : u + 1], PinholeIntrinsics(
        K.fx, K.fy, 0.0, 0.0)), [[0, 0, 2.0 / np.cos(a)]], atol=1e-4)


def test_box_room_depth_is_consistent_with_walls():
    from simloc.geometry import look_at

    T = look_at([2.0, 1.5, 1.2], [2.0, 3.0, 1.2])  # facing the y = 3 wall, 1.5 m away
    _, depth = render_box_frame(T, K, 160, 120)
    assert depth[60, 80] == pytest.approx(1.5, abs=1e-5)
    pw = depth_to_points(depth, K) @ T[:3, :3].T + T[:3, 3]
    on_wall = np.isclose(pw, 0, atol=1e-4) | np.isclose(pw, [4.0, 3.0, 2.5], atol=1e-4)
    assert on_wall.any(axis=1).all()


def test_register_depth_translation_only():
    depth = np.full((120, 160), 2.0, np.float32)  # fronto-parallel wall at 2 m
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]  # X_color = X_depth + (0, 0, 0.5): colour camera 0.5 m behind
    rig = CameraRig(width=160, height=120, depth=K, color=K, T_color_depth=T.tolist(),
                    registered=False)
    reg = register_depth_to_color(depth, rig)
    assert reg.shape == depth.shape
    np.testing.assert_allclose(reg[reg > 0], 2.5, atol=1e-5)
    assert (reg[40:80, 50:110] > 0).all()  # the centre is covered
    rig.registered = True
    assert register_depth_to_color(depth, rig) is depth


def test_sampling_policies():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(100, 3)).astype(np.float32)
    s, few = sample_points(pts, SamplingConfig(num_points=64), rng)
    assert s.shape == (64, 3) and not few and len({tuple(p) for p in s}) == 64
    s, few = sample_points(pts, SamplingConfig(num_points=256), rng)
    assert s.shape == (256, 3) and few
    with pytest.raises(FewPointsError, match="100 valid depth points, 256 wanted"):
        sample_points(pts, SamplingConfig(num_points=256, policy="skip"), rng)
    with pytest.raises(FewPointsError):
        sample_points(pts[:3], SamplingConfig(num_points=8), rng)
    s1, _ = sample_points(pts, SamplingConfig(num_points=16, method="fps"), np.random.default_rng(1))
    s2, _ = sample_points(pts, SamplingConfig(num_points=16, method="fps"), np.random.default_rng(1))
    np.testing.assert_array_equal(s1, s2)  # seeded
    with pytest.raises(ValueError, match="unknown sampling method 'grid'"):
        SamplingConfig(method="grid")


def test_image_transforms():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    cfg = ImageConfig()
    x, off = prepare_image(img, cfg)  # centre crop of the 256 x 341 resize
    assert x.shape == (3, 224, 224) and off == ((256 - 224) // 2, (341 - 224) // 2)
    small = ImageConfig.for_size(64)
    assert (small.resize, small.crop) == (73, 64)
    a, oa = prepare_image(img, small, rng=np.random.default_rng(5))
    b, ob = prepare_image(img, small, rng=np.random.default_rng(5))
    assert a.shape == (3, 64, 64) and oa == ob and torch.equal(a, b)
    flat = np.empty((480, 640, 3), np.uint8)
    flat[:] = [124, 116, 104]  # ~ImageNet mean -> ~0 after normalisation
    assert prepare_image(flat, cfg)[0].abs().max() < 0.1
    with pytest.raises(ValueError, match="expected crop >= 16 and resize >= crop"):
        ImageConfig(resize=100, crop=200)


def test_jet_depth():
    d = np.array([[0.0, 0.5, 5.0, 9.0]], np.float32)
    jet = jet_depth(d, 0.5, 5.0)
    assert jet.dtype == np.uint8 and jet.shape == (1, 4, 3)
    assert jet[0, 0].tolist() == [0, 0, 0]  # invalid -> black
    assert jet[0, 1, 2] > 100 and jet[0, 1, 0] < 50  # near -> blue
    assert jet[0, 2, 0] > 100 and jet[0, 2, 2] < 50  # far -> red
    assert jet[0, 3].tolist() == jet[0, 2].tolist()  # clipped
    x, _ = prepare_depth_image(np.full((480, 640), 2.0, np.float32), ImageConfig.for_size(64))
    assert x.shape == (3, 64, 64)


def _random_rotations(n, rng):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    ang = rng.uniform(0, np.pi, n)
    ang[:3] = [0.0, 1e-9, np.pi - 1e-6]
    return axis_angle_to_rotation(v * ang[:, None]), ang


def test_qlog_qexp_round_trip_and_rotation_matrices():
    rng = np.random.default_rng(0)
    R, ang = _random_rotations(200, rng)
    q = rotation_to_quaternion(R)
    lq = qlog(q)
    np.testing.assert_allclose(np.linalg.norm(lq, axis=1), ang / 2, atol=1e-6)  # |log q| = angle/2
    np.testing.assert_allclose(qlog(-q), lq, atol=1e-9)  # hemisphere handled
    q2 = qexp(lq)
    np.testing.assert_allclose(np.abs((q2 * q).sum(1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(quaternion_to_rotation(q2), R, atol=1e-6)
    # torch agrees with numpy and differentiates at zero
    lt = qlog(torch.tensor(q))
    np.testing.assert_allclose(lt.numpy(), lq, atol=1e-9)
    np.testing.assert_allclose(qexp(torch.tensor(lq)).numpy(), q2, atol=1e-9)
    z = torch.zeros(1, 3, requires_grad=True)
    qexp(z).sum().backward()
    assert torch.isfinite(z.grad).all()
    with pytest.raises(ValueError, match=r"expected shape \(..., 4\)"):
        qlog(np.zeros((2, 3)))


def test_pose_tq_round_trip_and_normalization():
    rng = np.random.default_rng(1)
    R, _ = _random_rotations(10, rng)
    T = np.tile(np.eye(4), (10, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = rng.normal(size=(10, 3)) * 3
    t, q = pose_to_tq(T)
    np.testing.assert_allclose(tq_to_pose(t, q), T, atol=1e-9)
    n = PoseNormalization.fit(t)
    tn = n.normalize(t)
    np.testing.assert_allclose(tn.mean(0), 0, atol=1e-9)
    np.testing.assert_allclose(np.sqrt((tn**2).sum(1).mean()), 1.0, atol=1e-9)
    np.testing.assert_allclose(n.denormalize(torch.tensor(tn)).numpy(), t, atol=1e-9)
    assert PoseNormalization.from_dict(n.to_dict()) == n


def test_metrics():
    rng = np.random.default_rng(2)
    R, ang = _random_rotations(50, rng)
    q = rotation_to_quaternion(R)
    ident = np.tile([1.0, 0, 0, 0], (50, 1))
    np.testing.assert_allclose(rotation_error_deg(q, ident), np.degrees(ang), atol=1e-5)
    np.testing.assert_allclose(rotation_error_deg(-q, q), 0, atol=1e-5)
    t = np.zeros((4, 3))
    tp = np.array([[0.03, 0, 0], [0, 0.08, 0], [0.2, 0, 0], [1, 0, 0]])
    te = translation_error(tp, t)
    np.testing.assert_allclose(te, [0.03, 0.08, 0.2, 1.0])
    s = summarize_errors(te, np.array([1.0, 9.0, 4.0, 1.0]))
    assert s["median_translation_m"] == pytest.approx(0.14)
    assert s["mean_rotation_deg"] == pytest.approx(3.75)
    assert s["within_5cm_5deg"] == 0.25
    assert s["within_10cm_10deg"] == 0.5
    assert s["within_25cm_25deg"] == 0.75
