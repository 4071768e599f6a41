"""Scene coordinates: the world point (x, y, z, metres) that each pixel sees, from a depth image
and the camera's pose; and depth sampled between pixel centres.

Pixel centres are at (u + 0.5, v + 0.5) (simloc's convention, and COLMAP's; ACE's and DSAC*'s
principal point at the image centre W/2, H/2 reads the same way). Two resolutions:
- full: one point per pixel, (H, W, 3) float32, NaN where the depth is invalid;
- stride 8: one point per 8x8 cell at the cell's centre (8 j + 4, 8 i + 4), what ACE and DSAC*
  predict; (3, ceil(H/8), ceil(W/8)) float32, (0, 0, 0) where invalid (DSAC*'s convention). The
  centre of a cell lies between four pixel centres: its depth is interpolated bilinearly in inverse
  depth (exact for a plane, whose inverse depth is affine in the image). Where those four pixels
  are not all valid or not one plane (a depth jump, a fold, sensor noise), the cell holds the point
  of pixel (8 j + 4, 8 i + 4) (the pixel ACE's 7-Scenes set-up samples): a surface point seen half a
  pixel right of and below the cell centre; invalid when that pixel's depth is.
"""

from __future__ import annotations

import functools

import numpy as np

from simloc.format import PinholeIntrinsics

STRIDE = 8
JUMP = 0.10  # relative depth spread above which four neighbouring pixels are not one surface
TWIST = 2e-3  # |1/z00 + 1/z11 - 1/z01 - 1/z10| * z_min above which they are not one plane


@functools.lru_cache(maxsize=8)
def _rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> tuple[np.ndarray, np.ndarray]:
    u = (np.arange(width, dtype=np.float64) + 0.5 - cx) / fx
    v = (np.arange(height, dtype=np.float64) + 0.5 - cy) / fy
    rx, ry = np.meshgrid(u, v)
    rx.setflags(write=False)
    ry.setflags(write=False)
    return rx, ry


def pixel_rays(width: int, height: int, K: PinholeIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(x/z, y/z) of the rays through the pixel centres, each (H, W) float64 (cached, read-only)."""
    return _rays(int(width), int(height), float(K.fx), float(K.fy), float(K.cx), float(K.cy))


def backproject(depth: np.ndarray, K: PinholeIntrinsics, T_world_cam: np.ndarray) -> np.ndarray:
    """depth (H, W) float metres (0 = invalid), intrinsics, (4, 4) camera-to-world ->
    (H, W, 3) float32 world points, NaN where depth is invalid."""
    depth = np.asarray(depth, np.float64)
    h, w = depth.shape
    rx, ry = pixel_rays(w, h, K)
    T = np.asarray(T_world_cam, np.float64)
    R, t = T[:3, :3], T[:3, 3]
    P = np.empty((h, w, 3), np.float32)
    z = np.where(depth > 0, depth, np.nan)
    for k in range(3):  # world = R (rx z, ry z, z) + t, one axis at a time
        P[..., k] = (R[k, 0] * rx + R[k, 1] * ry + R[k, 2]) * z + t[k]
    return P


def plane_blocks(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(inverse depth (H, W), ok (H-1, W-1)): ok[i, j] when the four pixels (i..i+1, j..j+1) are
    valid and lie on one plane (see the module docstring)."""
    d = np.asarray(depth, np.float64)
    with np.errstate(divide="ignore"):
        inv = np.where(d > 0, 1.0 / d, 0.0)
    a, b, c, e = d[:-1, :-1], d[:-1, 1:], d[1:, :-1], d[1:, 1:]
    lo = np.minimum(np.minimum(a, b), np.minimum(c, e))
    hi = np.maximum(np.maximum(a, b), np.maximum(c, e))
    twist = np.abs(inv[:-1, :-1] + inv[1:, 1:] - inv[:-1, 1:] - inv[1:, :-1]) * lo
    return inv, (lo > 0) & (hi - lo <= JUMP * lo) & (twist <= TWIST)


def interpolate_depth(inv: np.ndarray, ok: np.ndarray, x: np.ndarray, y: np.ndarray,
                      margin: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Depth at continuous image positions (x, y) (pixel centres at u + 0.5), interpolated in inverse
    depth between the four pixel centres around each position; up to `margin` pixels beyond the outer
    centres it is extrapolated. Returns (depth metres, valid), shaped like x; depth 0 where not valid."""
    h, w = inv.shape
    gx, gy = np.asarray(x, np.float64) - 0.5, np.asarray(y, np.float64) - 0.5  # pixel centres at integers
    with np.errstate(invalid="ignore"):
        valid = (gx >= -margin) & (gx <= w - 1 + margin) & (gy >= -margin) & (gy <= h - 1 + margin)
    x0 = np.clip(np.floor(np.where(valid, gx, 0)), 0, w - 2).astype(np.int64)
    y0 = np.clip(np.floor(np.where(valid, gy, 0)), 0, h - 2).astype(np.int64)
    k = y0 * w + x0
    valid &= ok.ravel()[y0 * (w - 1) + x0]
    fx, fy = gx - x0, gy - y0
    flat = inv.ravel()
    top = flat[k] + fx * (flat[k + 1] - flat[k])
    bottom = flat[k + w] + fx * (flat[k + w + 1] - flat[k + w])
    s = top + fy * (bottom - top)
    valid &= s > 0
    return np.where(valid, 1.0 / np.where(valid, s, 1.0), 0.0), valid


def cell_centres(width: int, height: int, stride: int = STRIDE) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of the cell centres (stride j + stride/2, stride i + stride/2), each (ceil(H/s), ceil(W/s))."""
    hc, wc = -(-height // stride), -(-width // stride)
    return np.meshgrid(np.arange(wc) * stride + stride / 2, np.arange(hc) * stride + stride / 2)


def scene_coords_stride(depth: np.ndarray, K: PinholeIntrinsics, T_world_cam: np.ndarray,
                        stride: int = STRIDE) -> np.ndarray:
    """depth (H, W) metres (0 = invalid) -> (3, ceil(H/stride), ceil(W/stride)) float32 world points
    at the cell centres, (0, 0, 0) where invalid (see the module docstring).

    A cell centre (stride j + stride/2, ...) is the corner shared by pixels stride/2 - 1 and stride/2
    of the cell in each direction, so its bilinear weights are 1/4 each: the four pixels are gathered
    directly (the same result as `interpolate_depth` there, without the full-image block test)."""
    depth = np.asarray(depth, np.float64)
    h, w = depth.shape
    x, y = cell_centres(w, h, stride)
    r1, c1 = y.astype(np.int64), x.astype(np.int64)  # pixel (8 j + 4, 8 i + 4) and its upper-left neighbours
    r0, c0 = r1 - 1, c1 - 1
    inside = (r1 < h) & (c1 < w)
    r1c, c1c = np.minimum(r1, h - 1), np.minimum(c1, w - 1)
    d = np.stack([depth[r0, c0], depth[r0, c1c], depth[r1c, c0], depth[r1c, c1c]])
    d[:, ~inside] = 0.0
    lo, hi = d.min(0), d.max(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    twist = np.abs(inv[0] + inv[3] - inv[1] - inv[2]) * lo
    valid = (lo > 0) & (hi - lo <= JUMP * lo) & (twist <= TWIST)
    z = np.where(valid, 4.0 / np.where(valid, inv.sum(0), 1.0), 0.0)
    # elsewhere: the point of pixel (8 j + 4, 8 i + 4), whose centre is half a pixel from the cell's
    near = ~valid & (d[3] > 0)
    x, y, z = np.where(near, c1 + 0.5, x), np.where(near, r1 + 0.5, y), np.where(near, d[3], z)
    X = np.stack([(x - K.cx) / K.fx * z, (y - K.cy) / K.fy * z, z], -1)
    T = np.asarray(T_world_cam, np.float64)
    P = X @ T[:3, :3].T + T[:3, 3]
    P[~(valid | near)] = 0.0
    return np.ascontiguousarray(P.transpose(2, 0, 1), dtype=np.float32)
