"""A closed camera tour through the free space of a mesh scene (a scanned or modelled room with
furniture in it), planned in that free space rather than placed and then pushed out of geometry.

The mesh's surfaces are voxelised, the distance to the nearest surface (the clearance field) is
computed, and at each height of the camera band the clearance of a slab as thick as the camera's
vertical sway is taken. The tour is a level set of that field:
the outer contour of the region where the clearance is at least some level, chosen at or above the
asked clearance (plus a margin for the camera's sideways sway) to trade the room the loop takes
in against the distance it keeps (up to the depth camera's 0.8 m minimum range). It so keeps
the same distance from walls and furniture all the way round, goes around obstacles, and sits
at the height with most room. When no loop keeps the asked clearance, `TourPlanningError` says how much
clearance the scene allows.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from scipy import ndimage

from simloc.errors import SimlocError

MARGIN = 0.1  # metres of clearance kept beyond the asked one, for the sideways sway of the camera
MIN_LOOP = 1.0  # metres: a shorter loop is no tour
NEAR_RANGE = 0.8  # metres: the depth camera's minimum range; a tour keeps content at least this far
WAYPOINT_SPACING = 0.3  # metres between waypoints along the tour


class TourPlanningError(SimlocError):
    """No closed tour with the asked clearance fits the scene's free space."""

    def __init__(self, message: str, allowed: float):
        super().__init__(message)
        self.allowed = allowed


@dataclass
class PlannedTour:
    waypoints: np.ndarray  # (N, 3) metres, a closed loop (the last point connects to the first)
    center: np.ndarray  # (3,) a point with room inside the loop (for look-at rays)
    level: float  # metres: the clearance (over the slab) along the tour
    length: float  # metres


def occupancy(meshes: list[trimesh.Trimesh], lo, hi, pitch: float) -> np.ndarray:
    """(X, Y, Z) bool grid over [lo, hi]: voxels that a surface of any mesh passes through."""
    shape = np.maximum(np.ceil((hi - lo) / pitch).astype(int), 1)
    occ = np.zeros(shape, bool)
    for m in meshes:
        pts, _ = trimesh.sample.sample_surface(m, int(m.area / pitch**2 * 3) + 200, seed=0)
        idx = np.floor((pts - lo) / pitch).astype(int)
        ok = np.all((idx >= 0) & (idx < shape), axis=1)
        occ[tuple(idx[ok].T)] = True
    return occ


def clearance_field(meshes, lo, hi, pitch: float) -> np.ndarray:
    """(X, Y, Z) float32 metres from each voxel centre to the nearest surface or the grid's edge."""
    free = ~occupancy(meshes, lo, hi, pitch)
    free = np.pad(free, 1, constant_values=False)  # beyond the bounds counts as wall
    return (ndimage.distance_transform_edt(free)[1:-1, 1:-1, 1:-1] * pitch).astype(np.float32)


def _largest_loop(mask: np.ndarray):
    """(contour (M, 2) grid indices (x, y), length in cells) of the largest outer contour of a 2-D mask."""
    found, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not found:
        return None, 0.0
    c = max(found, key=cv2.contourArea)
    if len(c) < 8 or cv2.contourArea(c) <= 0:
        return None, 0.0
    pts = c[:, 0, ::-1].astype(float)  # cv2 gives (column, row) = (y, x) of the (X, Y) array
    return pts, float(cv2.arcLength(c, True))


def _resample(loop_xy: np.ndarray, spacing: float) -> np.ndarray:
    """Smooth a closed polyline (circular Gaussian) and resample it at even arc length."""
    sigma = max(1.0, len(loop_xy) / 60)
    smooth = ndimage.gaussian_filter1d(loop_xy, sigma, axis=0, mode="wrap")
    closed = np.vstack([smooth, smooth[:1]])
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    n = max(8, int(s[-1] / spacing))
    t = np.linspace(0, s[-1], n, endpoint=False)
    return np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], 1)


def plan_tour(meshes, lo, hi, clearance: float, z_band, xy_region, sway_z: float = 0.12,
              source: str = "mesh", prefer_z: float | None = None) -> PlannedTour:
    """The tour (see the module docstring) inside xy_region ((xmin, ymin), (xmax, ymax)) at a height
    in z_band (zmin, zmax), all in metres. Raises TourPlanningError with the clearance the scene
    allows when no loop of at least MIN_LOOP metres keeps `clearance` + MARGIN."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pitch = float(np.clip((hi - lo).max() / 100, 0.04, 0.2))
    clear = clearance_field(meshes, lo, hi, pitch)
    k_sway = int(np.ceil(sway_z / pitch))
    slab = ndimage.minimum_filter1d(clear, 2 * k_sway + 1, axis=2, mode="nearest")
    centers = [lo[a] + (np.arange(clear.shape[a]) + 0.5) * pitch for a in range(3)]
    (x0, y0), (x1, y1) = xy_region
    inside = ((centers[0] >= x0) & (centers[0] <= x1))[:, None] & ((centers[1] >= y0) & (centers[1] <= y1))[None]
    ks = [k for k, z in enumerate(centers[2]) if z_band[0] <= z <= z_band[1]]
    if not ks:
        ks = [int(np.clip(np.searchsorted(centers[2], np.mean(z_band)), 0, clear.shape[2] - 1))]
    want = clearance + MARGIN
    target = max(want + 0.3, NEAR_RANGE + MARGIN)  # levels up to this count as room to see from
    prefer_z = float(np.mean(z_band)) if prefer_z is None else prefer_z
    fields = {k: np.where(inside, slab[:, :, k], 0.0) for k in ks}
    # a tour that takes in the room: at least 40 % of the region's perimeter, else any loop
    long_loop = max(MIN_LOOP, 0.4 * 2 * ((x1 - x0) + (y1 - y0)))
    allowed = 0.0
    for min_len in (long_loop, MIN_LOOP):
        best, best_score = None, -np.inf
        for k, field in fields.items():
            for level in np.arange(pitch, float(field.max()), pitch / 2):
                loop, cells = _largest_loop(field >= level)
                if loop is None or cells * pitch < min_len:
                    break  # higher levels only shrink the loop
                allowed = max(allowed, level - MARGIN)
                if level < want:
                    continue
                # the loop that takes in most of the room, a little away from the asked clearance
                area = cv2.contourArea(loop.astype(np.float32)) * pitch**2
                score = area * min(1.0, level / target) ** 2 * (1.0 - 0.3 * min(1.0, abs(centers[2][k] - prefer_z)))
                if score > best_score:
                    best, best_score = (k, level, loop), score
        if best is not None:
            break
    if best is None:
        allowed = max(allowed, 0.0)
        raise TourPlanningError(
            f"{source}: no closed camera tour keeps {clearance:g} m from the mesh at heights "
            f"{z_band[0]:.2f}-{z_band[1]:.2f} m; this scene allows about {allowed:.2f} m "
            f"(pass --clearance {max(allowed, 0.01):.2f} or less, or give --volume-min/--volume-max)", allowed)
    k, level, loop = best
    xy = lo[:2] + (_resample(loop, WAYPOINT_SPACING / pitch) + 0.5) * pitch
    z = float(centers[2][k])
    way = np.column_stack([xy, np.full(len(xy), z)])
    # a point with room inside the loop: the loop's centroid when it is free, else the freest point
    field = fields[k]
    c_idx = np.clip(((way[:, :2].mean(0) - lo[:2]) / pitch).astype(int), 0, np.array(field.shape) - 1)
    if field[tuple(c_idx)] < clearance:
        c_idx = np.array(np.unravel_index(np.argmax(field), field.shape))
    center = np.array([*(lo[:2] + (c_idx + 0.5) * pitch), z])
    length = float(np.linalg.norm(np.diff(np.vstack([way, way[:1]]), axis=0), axis=1).sum())
    return PlannedTour(waypoints=way, center=center, level=float(level), length=length)
