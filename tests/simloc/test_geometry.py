"""Frame conventions: OpenCV/OpenGL conversion, rigid inverse, look_at, quaternions."""

import numpy as np
import pytest

from simloc.geometry import (
    axis_angle_to_rotation,
    check_rigid,
    invert_rigid,
    look_at,
    opencv_to_opengl,
    opengl_to_opencv,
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


def test_opencv_to_opengl_flips_y_and_z_axes_only():
    T = random_poses(1)[0]
    G = opencv_to_opengl(T)
    np.testing.assert_allclose(G[:3, 0], T[:3, 0])  # x right in both
    np.testing.assert_allclose(G[:3, 1], -T[:3, 1])  # OpenGL y up = -OpenCV y down
    np.testing.assert_allclose(G[:3, 2], -T[:3, 2])  # OpenGL looks down -z
    np.testing.assert_allclose(G[:3, 3], T[:3, 3])  # same camera centre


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
