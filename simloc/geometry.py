"""Frame conventions shared by the whole project: OpenCV/OpenGL camera conversion,
rigid transforms and quaternions (w, x, y, z).

Camera frame: OpenCV (x right, y down, z forward). `T_world_cam` maps camera
coordinates to world coordinates (what 7-Scenes `pose.txt` stores).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# diag(1, -1, -1, 1): flips y and z, mapping OpenCV camera axes to OpenGL camera axes and back.
_CV_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def opencv_to_opengl(T_world_cam: np.ndarray) -> np.ndarray:
    """Convert a camera-to-world pose between the OpenCV and OpenGL camera conventions.

    The conversion is its own inverse: the same function maps OpenGL poses back to OpenCV.
    T_world_cam: (..., 4, 4) camera-to-world. Returns (..., 4, 4).
    """
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"expected a (..., 4, 4) pose, got shape {T.shape}")
    return T @ _CV_FROM_GL


opengl_to_opencv = opencv_to_opengl


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Invert a rigid transform (..., 4, 4) using R^T rather than a general inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ t[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def rigidity_error(T: np.ndarray) -> float:
    """Largest deviation of T from a rigid transform: |R^T R - I|, |det R - 1|, last row."""
    T = np.asarray(T, dtype=np.float64)
    R = T[:3, :3]
    ortho = np.abs(R.T @ R - np.eye(3)).max()
    det = abs(np.linalg.det(R) - 1.0)
    row = np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0])).max()
    return float(max(ortho, det, row))


def check_rigid(T: np.ndarray, tol: float = 1e-4, what: str = "pose") -> np.ndarray:
    """Return T as float64 (4, 4) or raise ValueError naming `what` if it is not rigid."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{what}: expected a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{what}: contains non-finite values")
    err = rigidity_error(T)
    if err > tol:
        raise ValueError(
            f"{what}: not a rigid transform (rotation not orthonormal with det +1, or last row "
            f"not [0 0 0 1]; deviation {err:.2e} > {tol:.0e})"
        )
    return T


def optical_axes(T_world_cam: np.ndarray) -> np.ndarray:
    """Unit viewing directions (N, 3) (the camera's +z axis in the world) of (N, 4, 4) T_world_cam
    poses, normalised: tracked rotations are orthonormal only to about 3e-4."""
    z = np.asarray(T_world_cam)[:, :3, 2]
    return z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0), roll: float = 0.0) -> np.ndarray:
    """OpenCV camera-to-world pose at `eye` whose optical axis (+z) points at `target`.

    The image's down axis (+y) is as close as possible to -up; `roll` (radians) turns the
    camera about its optical axis afterwards.
    """
    return look_at_many(np.asarray(eye, dtype=np.float64)[None], np.asarray(target, dtype=np.float64)[None], up,
                        np.array([roll], dtype=np.float64))[0]


def look_at_many(eyes: np.ndarray, targets: np.ndarray, up=(0.0, 0.0, 1.0), rolls=None) -> np.ndarray:
    """(N, 4, 4) look_at poses for (N, 3) eyes and targets and (N,) rolls (radians, default 0).

    Every pose gets the float operations that one look_at call gives it, in the same order (cross
    products and norms per row, the roll as one 3 x 3 product per rolled pose), so a trajectory
    planned with it is bit for bit the one planned pose by pose, at a fraction of the time (a
    1000-frame sequence: numpy's cross on 3-vectors costs about 70 us a call).
    """
    eye = np.asarray(eyes, dtype=np.float64)
    z = np.asarray(targets, dtype=np.float64) - eye
    n = np.linalg.norm(z, axis=1)
    if np.any(n < 1e-9):
        raise ValueError("look_at: eye and target coincide")
    z = z / n[:, None]
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    vertical = np.linalg.norm(x, axis=1) < 1e-6  # looking straight up or down: pick any horizontal x
    if vertical.any():
        x[vertical] = np.cross(z[vertical], np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x, axis=1)[:, None]
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=2)
    if rolls is not None:
        for i in np.flatnonzero(np.asarray(rolls)):
            c, s = np.cos(rolls[i]), np.sin(rolls[i])
            R[i] = R[i] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T = np.zeros((len(eye), 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = eye
    T[:, 3, 3] = 1.0
    return T


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) to unit quaternions (..., 4) as (w, x, y, z), w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"expected rotation matrices of shape (..., 3, 3), got {R.shape}")
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    q[q[:, 0] < 0] *= -1
    return q.reshape(*R.shape[:-2], 4)


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) as (w, x, y, z) to rotation matrices (..., 3, 3); normalises q."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"expected quaternions of shape (..., 4), got {q.shape}")
    if np.any(np.linalg.norm(q, axis=-1) < 1e-12):
        raise ValueError("quaternion of zero norm")
    R = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_matrix()
    return R.reshape(*q.shape[:-1], 3, 3)


def axis_angle_to_rotation(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) in radians to rotation matrices (..., 3, 3)."""
    v = np.asarray(rotvec, dtype=np.float64)
    return Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(*v.shape[:-1], 3, 3)
