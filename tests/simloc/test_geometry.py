"""Frame conventions: OpenCV/OpenGL conversion, rigid inverse, look_at, quaternions."""

import os

import numpy as np
import pytest

from simloc.geometry import (
    axis_angle_to_rotation,
    check_rigid,
    invert_rigid,
    look_at,
    opencv_to_opengl,
    opengl_to_opencv,
    optical_axes,
    quaternion_to_rotation,
    rotation_to_quaternion,
)


def random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = axis_angle_to_rotation(rng.normal(size=(n, 3)))
    T[:, :3, 3] = rng.normal(size=(n, 3))
    return T


def test_opencv_opengl_round_trip_is_identity():
    T = random_poses(50)
    np.testing.assert_allclose(opengl_to_opencv(opencv_to_opengl(T)), T, atol=1e-12)


def _camera_looking_along_world_x() -> np.ndarray:
    """OpenCV camera at (1, 2, 1.5) looking along world +x, image right = world -y, image down =
    world -z, written out by hand (x right, y down, z forward: the OpenCV axes)."""
    T = np.eye(4)
    T[:3, 0] = [0.0, -1.0, 0.0]
    T[:3, 1] = [0.0, 0.0, -1.0]
    T[:3, 2] = [1.0, 0.0, 0.0]
    T[:3, 3] = [1.0, 2.0, 1.5]
    return T


def test_opencv_to_opengl_against_the_opengl_convention_written_out():
    # OpenGL camera: x right, y up, looking down -z (pyrender's and OpenGL's convention)
    G = opencv_to_opengl(_camera_looking_along_world_x())
    expected = np.array([[0.0, 0.0, -1.0, 1.0],
                         [-1.0, 0.0, 0.0, 2.0],
                         [0.0, 1.0, 0.0, 1.5],
                         [0.0, 0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(G, expected)
    # a point 2 m ahead, 0.5 m to the right and 0.3 m up: in front (z < 0) and up (y > 0) for OpenGL
    p = np.array([3.0, 1.5, 1.8, 1.0])
    np.testing.assert_allclose(np.linalg.inv(G) @ p, [0.5, 0.3, -2.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(invert_rigid(_camera_looking_along_world_x()) @ p, [0.5, -0.3, 2.0, 1.0], atol=1e-12)


def test_opengl_pose_projects_where_the_opencv_intrinsics_say():
    """pyrender's own projection of the converted pose lands on the OpenCV pixel u = fx X/Z + cx."""
    # pyrender imports OpenGL: choose the platform first, as simloc.render.gl.configure_gl would,
    # or later in-process renders in this test process find OpenGL set up for another one
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    pyrender = pytest.importorskip("pyrender")
    fx, fy, cx, cy, w, h = 500.0, 480.0, 330.0, 235.0, 640, 480
    cam = pyrender.IntrinsicsCamera(fx, fy, cx, cy, znear=0.05, zfar=100.0)
    P = cam.get_projection_matrix(w, h)
    T_cv = random_poses(1, seed=3)[0]
    pts_cam = np.array([[0.3, -0.2, 2.0], [-1.0, 0.5, 4.0], [0.0, 0.0, 1.0]])
    pts_world = (T_cv[:3, :3] @ pts_cam.T).T + T_cv[:3, 3]
    u_cv = fx * pts_cam[:, 0] / pts_cam[:, 2] + cx
    v_cv = fy * pts_cam[:, 1] / pts_cam[:, 2] + cy
    G = opencv_to_opengl(T_cv)
    clip = (P @ np.linalg.inv(G) @ np.c_[pts_world, np.ones(3)].T).T
    ndc = clip[:, :3] / clip[:, 3:]
    u_gl = (ndc[:, 0] + 1) / 2 * w
    v_gl = (1 - ndc[:, 1]) / 2 * h  # image rows grow downwards
    np.testing.assert_allclose(u_gl, u_cv, atol=1e-9)
    np.testing.assert_allclose(v_gl, v_cv, atol=1e-9)


def test_invert_rigid_matches_general_inverse():
    T = random_poses(20)
    np.testing.assert_allclose(invert_rigid(T), np.linalg.inv(T), atol=1e-10)


def test_look_at_points_optical_axis_at_target_with_image_down_towards_floor():
    eye, target = np.array([1.0, 2.0, 1.5]), np.array([3.0, 1.0, 0.5])
    T = look_at(eye, target)
    check_rigid(T)
    z = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(T[:3, 2], z, atol=1e-12)
    assert T[2, 1] < 0  # image y (down) has a negative world-z component
    assert abs(T[2, 0]) < 1e-12  # no roll: image x is horizontal


def test_optical_axes_point_at_the_target_and_are_unit_even_for_a_scaled_rotation():
    rng = np.random.default_rng(3)
    eyes, targets = rng.normal(size=(6, 3)), rng.normal(size=(6, 3)) + 5.0
    T = np.stack([look_at(e, t) for e, t in zip(eyes, targets)])
    T[:, :3, :3] *= 1.0 + 3e-4  # a tracked rotation, orthonormal only to ~3e-4
    z = (targets - eyes) / np.linalg.norm(targets - eyes, axis=1, keepdims=True)
    np.testing.assert_allclose(optical_axes(T), z, atol=1e-12)


def test_quaternion_round_trip_and_hemisphere():
    T = random_poses(100, seed=1)
    q = rotation_to_quaternion(T[:, :3, :3])
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_rotation(q), T[:, :3, :3], atol=1e-10)
    np.testing.assert_allclose(quaternion_to_rotation(-q), T[:, :3, :3], atol=1e-10)


def test_check_rigid_rejects_scaled_rotation():
    T = np.eye(4)
    T[:3, :3] *= 1.1
    with pytest.raises(ValueError, match="not a rigid transform"):
        check_rigid(T, what="frame-000000.pose.txt")
