"""Depth registered to the colour camera, for rigs whose depth and colour cameras differ (the real
7-Scenes Kinect, `simloc render --rig 7scenes`): a pure function of (depth image, rig).

For every colour pixel the depth is the distance (colour-camera z) at which the ray through its
centre meets the surface that the depth image describes: a first guess from splatting every depth
pixel into the colour image (nearest pixel, nearest surface wins), then the intersection of the ray
with that surface, interpolated in inverse depth between the four depth pixels around the ray's
image (`scene_coords.interpolate_depth`, exact for planes), by fixed-point iteration (the 2.6 cm
baseline moves the ray's image by a fraction of a pixel per step). Where those four pixels are not
one plane (a depth jump, a fold, a hole) the splatted guess is kept: there the registered depth is
that of the nearest depth pixel, up to half a colour pixel beside the ray.
"""

from __future__ import annotations

import numpy as np

from simloc.dataset.export.scene_coords import interpolate_depth, pixel_rays, plane_blocks
from simloc.format import CameraRig

ITERATIONS = 2


def splat(depth_d: np.ndarray, rig: CameraRig, shape: tuple[int, int]) -> np.ndarray:
    """Forward splat: every valid depth pixel into the colour image of `shape` (H, W), the nearest
    colour-camera z per colour pixel; (H, W) float32 metres, 0 where nothing lands."""
    h, w = shape
    rx, ry = pixel_rays(depth_d.shape[1], depth_d.shape[0], rig.depth)
    ok = depth_d > 0
    z = depth_d[ok].astype(np.float64)
    T = np.asarray(rig.T_color_depth, np.float64)
    Xc = T[:3, :3] @ np.stack([rx[ok] * z, ry[ok] * z, z]) + T[:3, 3:4]
    Xc = Xc[:, Xc[2] > 1e-6]
    col = np.floor(rig.color.fx * Xc[0] / Xc[2] + rig.color.cx).astype(np.int64)
    row = np.floor(rig.color.fy * Xc[1] / Xc[2] + rig.color.cy).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    flat = np.full(h * w, np.inf)
    np.minimum.at(flat, row[inside] * w + col[inside], Xc[2, inside])
    flat[~np.isfinite(flat)] = 0.0
    return flat.reshape(h, w).astype(np.float32)


def register_depth(depth_d: np.ndarray, rig: CameraRig, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Depth of the depth camera (H_d, W_d) float32 metres, 0 = invalid -> depth of the colour camera
    (`shape`, default the same size) float32 metres (colour-camera z), 0 = invalid.
    A registered rig returns its depth unchanged."""
    depth_d = np.asarray(depth_d, np.float32)
    if rig.registered:
        return depth_d
    shape = tuple(shape or depth_d.shape)
    guess = splat(depth_d, rig, shape).ravel()
    todo = np.flatnonzero(guess > 0)  # only pixels that a depth pixel landed in
    z = guess[todo].astype(np.float64)
    inv, ok = plane_blocks(depth_d)
    T = np.asarray(rig.T_color_depth, np.float64)
    Rt, t = T[:3, :3].T, T[:3, 3]
    v, u = np.divmod(todo, shape[1])
    c = rig.color
    ray = np.stack([(u + 0.5 - c.cx) / c.fx, (v + 0.5 - c.cy) / c.fy, np.ones(len(todo))])
    a = Rt @ ray  # the ray in depth-camera coordinates: X_d(z) = z a - b for colour-camera z
    b = Rt @ t
    for _ in range(ITERATIONS):
        Xd = a * z - b[:, None]
        front = Xd[2] > 1e-6
        zx = np.where(front, Xd[2], 1.0)
        # a colour pixel that a depth pixel landed in may see the image up to 1 px beyond its outer centres
        zd, valid = interpolate_depth(inv, ok, rig.depth.fx * Xd[0] / zx + rig.depth.cx,
                                      rig.depth.fy * Xd[1] / zx + rig.depth.cy, margin=1.0)
        valid &= front
        z = np.where(valid, (zd + b[2]) / a[2], z)  # the colour z whose depth-camera z is zd
    out = np.zeros(shape[0] * shape[1], np.float32)
    out[todo] = z
    return out.reshape(shape)
