"""Analytic ideal depth maps (walls, boxes in front of walls, tilted planes) for tests,
benchmarks and calibration of the sensor models without a renderer."""

from __future__ import annotations

import numpy as np

K_KINECT = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])


def wall(z_m: float, h: int = 480, w: int = 640) -> np.ndarray:
    """A fronto-parallel wall at z_m metres: (H, W) float32."""
    return np.full((h, w), z_m, dtype=np.float32)


def box_on_wall(z_box: float, z_wall: float, box: tuple[int, int, int, int] = (160, 320, 260, 400),
                h: int = 480, w: int = 640) -> np.ndarray:
    """A fronto-parallel box face at z_box over rows box[0]:box[1], columns box[2]:box[3]
    in front of a wall at z_wall."""
    d = wall(z_wall, h, w)
    r0, r1, c0, c1 = box
    d[r0:r1, c0:c1] = z_box
    return d


def plane(n_cam: np.ndarray, dist_m: float, K: np.ndarray = K_KINECT, h: int = 480,
          w: int = 640) -> np.ndarray:
    """Depth of the plane n . X = dist_m (camera frame, n a unit normal, n_z > 0 faces away):
    z = dist / (n . r) with r = K^-1 (u, v, 1). Pixels whose ray misses (n . r <= 0) are 0."""
    n = np.asarray(n_cam, dtype=np.float64)
    n = n / np.linalg.norm(n)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rx = (u - K[0, 2]) / K[0, 0]
    ry = (v - K[1, 2]) / K[1, 1]
    nr = n[0] * rx + n[1] * ry + n[2]
    z = np.where(nr > 1e-9, dist_m / np.where(nr > 1e-9, nr, 1.0), 0.0)
    return z.astype(np.float32)


def tilted_plane(z_centre: float, angle_deg: float, K: np.ndarray = K_KINECT, h: int = 480,
                 w: int = 640) -> np.ndarray:
    """A plane through (0, 0, z_centre) turned by angle_deg about the camera's y axis."""
    a = np.radians(angle_deg)
    n = np.array([np.sin(a), 0.0, np.cos(a)])
    return plane(n, z_centre * np.cos(a), K, h, w)


def room_view(K: np.ndarray = K_KINECT, h: int = 480, w: int = 640) -> np.ndarray:
    """A room-like view: back wall at 3.4 m, a side wall, the floor, a table and a box.

    Covers 1-4 m with edges, slanted surfaces and occlusions (what a Kinect sees indoors).
    """
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rx = (u - K[0, 2]) / K[0, 0]
    ry = (v - K[1, 2]) / K[1, 1]
    inf = np.float64(np.inf)

    def hit(den, num):  # depth where the ray meets {coordinate * z = num}, inf where it does not
        ok = den * num > 1e-9
        return np.where(ok, num / np.where(ok, den, 1.0), inf)

    z = np.full((h, w), 3.4)  # back wall
    z = np.minimum(z, hit(ry, 1.0))  # floor 1.0 m below the camera
    z = np.minimum(z, hit(rx, -1.3))  # side wall 1.3 m to the left
    # table top 0.35 m below the camera, x = -0.2 .. 0.9, z = 1.5 .. 2.3
    zt = hit(ry, 0.35)
    zt_f = np.where(np.isfinite(zt), zt, 0.0)
    on = (zt >= 1.5) & (zt <= 2.3) & (rx * zt_f >= -0.2) & (rx * zt_f <= 0.9)
    z = np.where(on, np.minimum(z, zt), z)
    # front face of the table at z = 1.5, 5 cm high
    on = (ry * 1.5 >= 0.35) & (ry * 1.5 <= 0.40) & (rx * 1.5 >= -0.2) & (rx * 1.5 <= 0.9)
    z = np.where(on, np.minimum(z, 1.5), z)
    # a box on the floor, front face at z = 1.3, x = -0.8 .. -0.45, from 0.2 m below the camera
    on = (ry * 1.3 >= 0.2) & (rx * 1.3 >= -0.8) & (rx * 1.3 <= -0.45)
    z = np.where(on, np.minimum(z, 1.3), z)
    return z.astype(np.float32)
