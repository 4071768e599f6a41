"""A digital twin's hole map: per surface voxel of the twin's world frame, how often the real sensor
returned no depth there in the frames the twin was fused from (`simloc calibrate --recording` builds
it beside the profile; kinect_v1's appearance term reads it as its ``surface`` feature).

Real Kinect v1 holes stick to surfaces: on the 7-Scenes redkitchen recording a frame's holes, warped
through the twin to a frame 1 s later, still overlap that frame's holes at IoU 0.42 (docs/real-recordings.md).
What makes a surface lose the pattern (its near-infrared reflectance, gloss, fine structure) is not
in the twin's visible colour, but it is in the recording: this map is that measurement, an IR
"material" per 2 cm voxel. It only means something for renders of the twin it was built on (its
world frame); elsewhere every lookup falls outside and gives the prior rate.

File: an .npz with format, voxel (m), prior (the overall hole rate), keys (int64 voxel ids), holes
and seen (float32 counts per voxel).
"""

from __future__ import annotations

import functools
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simloc.errors import ParameterError
from simloc.format.atomic import atomic_write_bytes

HOLE_MAP_FORMAT = "simloc-hole-map/1"
_M = np.int64(1 << 20)  # voxel index range per axis (keys pack i, j, k + _OFF in 20 bits each)
_OFF = np.int64(1 << 19)
PRIOR_WEIGHT = 2.0  # pseudo-observations of the prior rate per voxel (a voxel seen once says little)


def _keys(points_w: np.ndarray, voxel: float) -> np.ndarray:
    ijk = np.floor(points_w / voxel).astype(np.int64) + _OFF
    ijk = np.clip(ijk, 0, _M - 1)
    return (ijk[:, 0] * _M + ijk[:, 1]) * _M + ijk[:, 2]


def world_points(depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(N, 3) world points of the pixels `mask` of depth_m (OpenCV camera, K (3, 3), T_world_cam (4, 4))."""
    v, u = np.nonzero(mask)
    z = depth_m[v, u].astype(np.float64)
    P = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
    T = np.asarray(T_world_cam, np.float64)
    return P @ T[:3, :3].T + T[:3, 3]


@dataclass
class HoleMap:
    """Hole counts per voxel: keys (sorted, unique), holes and seen (float32), voxel edge (m), prior."""

    voxel: float
    keys: np.ndarray
    holes: np.ndarray
    seen: np.ndarray
    prior: float

    @classmethod
    def build(cls, views, voxel: float = 0.02) -> HoleMap:
        """views: iterable of (ref depth (H, W) m, real holes (H, W) bool, covered (H, W) bool, K, T_world_cam):
        the twin's ideal depth at a fused frame's pose, that frame's real holes and the pixels counted."""
        parts_k, parts_h, parts_n = [], [], []
        n_holes = n_seen = 0
        for ref, holes, covered, K, T in views:
            k = _keys(world_points(ref, K, T, covered), voxel)
            h = holes[covered].astype(np.float32)
            uk, inv = np.unique(k, return_inverse=True)
            parts_k.append(uk)
            parts_h.append(np.bincount(inv, weights=h, minlength=uk.size).astype(np.float32))
            parts_n.append(np.bincount(inv, minlength=uk.size).astype(np.float32))
            n_holes += float(h.sum())
            n_seen += h.size
        if not parts_k:
            raise ValueError("HoleMap.build: no views")
        k = np.concatenate(parts_k)
        uk, inv = np.unique(k, return_inverse=True)
        holes = np.bincount(inv, weights=np.concatenate(parts_h), minlength=uk.size).astype(np.float32)
        seen = np.bincount(inv, weights=np.concatenate(parts_n), minlength=uk.size).astype(np.float32)
        return cls(float(voxel), uk, holes, seen, n_holes / max(n_seen, 1))

    def frequency(self, depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
        """(H, W) float32: the shrunk hole frequency (holes + w prior) / (seen + w) of each pixel's voxel
        (w = PRIOR_WEIGHT), the prior where the voxel was never seen or the pixel has no surface."""
        out = np.full(depth_m.shape, np.float32(self.prior), np.float32)
        mask = depth_m > 0
        if not mask.any() or self.keys.size == 0:
            return out
        k = _keys(world_points(depth_m, np.asarray(K, np.float64), T_world_cam, mask), self.voxel)
        i = np.clip(np.searchsorted(self.keys, k), 0, self.keys.size - 1)
        hit = self.keys[i] == k
        f = np.full(k.size, np.float32(self.prior), np.float32)
        f[hit] = (self.holes[i[hit]] + PRIOR_WEIGHT * self.prior) / (self.seen[i[hit]] + PRIOR_WEIGHT)
        out[mask] = f
        return out

    def save(self, path: str | Path) -> None:
        buf = io.BytesIO()
        np.savez_compressed(buf, format=np.array(HOLE_MAP_FORMAT), voxel=np.float64(self.voxel),
                            prior=np.float64(self.prior), keys=self.keys, holes=self.holes, seen=self.seen)
        atomic_write_bytes(Path(path), buf.getvalue())


def load_hole_map(path: str | Path) -> HoleMap:
    """Read a hole map; ParameterError naming the file and what is wrong."""
    return _load(str(Path(path).resolve()))


@functools.lru_cache(maxsize=4)
def _load(path: str) -> HoleMap:
    p = Path(path)
    if not p.is_file():
        raise ParameterError(f"kinect_v1: hole_map {p}: file not found (simloc calibrate --recording writes it "
                             f"beside the profile)")
    try:
        with np.load(p, allow_pickle=False) as d:
            fmt = str(d["format"])
            m = HoleMap(float(d["voxel"]), d["keys"].astype(np.int64), d["holes"].astype(np.float32),
                        d["seen"].astype(np.float32), float(d["prior"]))
    except (OSError, ValueError, KeyError) as e:
        raise ParameterError(f"kinect_v1: hole_map {p}: not a hole map ({e})") from None
    if fmt != HOLE_MAP_FORMAT:
        raise ParameterError(f"kinect_v1: hole_map {p}: format {fmt!r}, expected {HOLE_MAP_FORMAT!r}")
    n = m.keys.size
    if m.holes.shape != (n,) or m.seen.shape != (n,) or not (m.voxel > 0) or not 0 <= m.prior <= 1 \
            or (n > 1 and np.any(np.diff(m.keys) <= 0)) or np.any(m.holes > m.seen) or np.any(m.holes < 0):
        raise ParameterError(f"kinect_v1: hole_map {p}: inconsistent arrays (keys sorted and unique, "
                             f"0 <= holes <= seen, voxel > 0, prior in [0, 1] expected)")
    return m
