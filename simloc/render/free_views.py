"""New camera poses over a digital twin's free space (`simloc render --scene TWIN.ply --poses free-space`).

The way view-synthesis methods for pose regression pick new views (LENS, Moreau et al. 2022):

1. The recording: the poses of the sequences the twin was fused from that the source's TrainSplit.txt
   lists (never a test sequence's poses). Up is the direction most orthogonal to their image x axes
   (hand-held cameras barely roll; `align_to_volume`'s rule).
2. The camera volume: the recording's camera centres, in a horizontal frame along their principal
   axes, their bounds grown by VOLUME_MARGIN in both horizontal directions; heights within the
   recorded range.
3. Free space: voxel centres of the scene's clearance grid inside that volume, at least `clearance`
   from every twin surface, that some recorded depth view saw as empty (in front of the surface it
   measured, by at least the grid pitch): space behind walls or never looked at is not free.
4. Camera centres spread evenly: farthest-point order over those voxels (each moved by a seeded draw
   inside its voxel), from a seeded start.
5. A view direction per centre: towards a random point of the twin's surface at a distance within
   TARGET_RANGE, with the view's elevation within the recorded range (widened by ANGLE_MARGIN) and a
   roll drawn from the recorded rolls. The view is drawn (depth only, small) and rejected while its
   unobserved share (pixels where the twin has no surface) exceeds `max_unobserved`; after
   DIRECTION_TRIES rejections the centre is dropped and the next one in the order is tried.
6. Sequences of at most SEQUENCE_FRAMES views, each ordered by a greedy nearest-pose walk. The views
   are stills: consecutive views are far apart, so the colour model gets no motion between them (no
   motion blur) rather than an implausible one.

Pose distance, as the project defines it: |t_a - t_b| + 1 m per 30 degrees between view directions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simloc.errors import SimlocError
from simloc.format import (
    DatasetFormatError,
    list_sequence_frames,
    read_pose,
    read_split,
    sequence_dir_name,
)
from simloc.format.progress import progress as show_progress
from simloc.geometry import look_at, optical_axes

VOLUME_MARGIN = 0.5  # metres added to the recorded camera centres' horizontal bounds
TARGET_RANGE = (0.8, 3.5)  # metres from the camera to the surface point it looks at (Kinect v1's range)
ANGLE_MARGIN = 5.0  # degrees added to the recorded elevation range
DIRECTION_TRIES = 8
SEQUENCE_FRAMES = 1000
CHECK_WIDTH = 80  # views are checked for unobserved pixels at this width
CARVE_VIEWS = 120  # recorded views (evenly picked) that carve free space
METRES_PER_30_DEG = 1.0
MAX_PASSES = 20  # walks through the free centres (more views than free voxels revisit them)


def pose_distance(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """(A, 4, 4) x (B, 4, 4) -> (A, B): metres between camera centres + 1 m per 30 deg between view
    directions (optical axes, normalised: recorded rotations are orthonormal only to about 3e-4)."""
    za, zb = optical_axes(T_a), optical_axes(T_b)
    ang = np.degrees(np.arccos(np.clip(za @ zb.T, -1.0, 1.0)))
    dt = np.linalg.norm(T_a[:, None, :3, 3] - T_b[None, :, :3, 3], axis=2)
    return dt + METRES_PER_30_DEG * ang / 30.0


def nearest_pose_distance(T_query: np.ndarray, T_ref: np.ndarray, chunk: int = 256) -> np.ndarray:
    """(Q,) distance (pose_distance) from every query pose to its nearest reference pose."""
    out = np.empty(len(T_query))
    for a in range(0, len(T_query), chunk):
        out[a:a + chunk] = pose_distance(T_query[a:a + chunk], T_ref).min(axis=1)
    return out


def recording_poses(twin: dict) -> dict[int, np.ndarray]:
    """{sequence: (N, 4, 4)} of the training sequences a twin was fused from (TWIN.json "source")."""
    src = twin.get("source") or {}
    root = Path(src.get("data", ""))
    split = root / "TrainSplit.txt"
    if not split.is_file():
        raise SimlocError(f"--poses free-space: the twin's source {root} (TWIN.json source.data) has no "
                          f"TrainSplit.txt; the recording's training poses are needed to bound the views")
    try:
        train = set(read_split(split))
    except DatasetFormatError as e:
        raise SimlocError(str(e)) from None
    seqs = [s for s in (src.get("sequences") or sorted(train)) if s in train]
    if not seqs:
        raise SimlocError(f"--poses free-space: none of the sequences the twin was fused from "
                          f"({src.get('sequences')}) is a training sequence of {root}; test poses are never read")
    out = {}
    for s in seqs:
        refs = list_sequence_frames(root / sequence_dir_name(s), s)
        out[s] = np.stack([read_pose(r.pose_path) for r in refs])
    return out


def up_direction(T: np.ndarray) -> np.ndarray:
    """Unit up vector of hand-held cameras (N, 4, 4): most orthogonal to all image x axes, on the
    side of their mean -y (the mean -y itself when the x axes did not turn more than they rolled)."""
    X = T[:, :3, 0] / np.linalg.norm(T[:, :3, 0], axis=1, keepdims=True)
    minus_y = -T[:, :3, 1].mean(axis=0)
    w, V = np.linalg.eigh(X.T @ X / len(X))
    up = V[:, 0] if w[1] > max(10 * w[0], 1e-5) else minus_y  # x axes that turned (in yaw) more than they rolled
    up = up if np.dot(up, minus_y) >= 0 else -up
    return up / np.linalg.norm(up)


@dataclass
class ViewVolume:
    """The recording's camera volume: a box in the frame (e1, e2, up), e1/e2 horizontal."""

    up: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    lo: np.ndarray  # (3,) in (e1, e2, up) coordinates
    hi: np.ndarray
    elevation_deg: tuple  # recorded view elevation range
    rolls: np.ndarray  # recorded rolls, radians

    def coords(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points) @ np.stack([self.e1, self.e2, self.up], axis=1)

    def contains(self, points: np.ndarray, pad: float = 0.0) -> np.ndarray:
        c = self.coords(points)
        return np.all((c >= self.lo - pad) & (c <= self.hi + pad), axis=1)

    def clip(self, points: np.ndarray) -> np.ndarray:
        """Points moved (along e1, e2, up) into the box."""
        c = self.coords(points)
        B = np.stack([self.e1, self.e2, self.up], axis=1)
        return np.asarray(points) + (np.clip(c, self.lo, self.hi) - c) @ B.T


def view_volume(T: np.ndarray, margin: float = VOLUME_MARGIN) -> ViewVolume:
    up = up_direction(T)
    P = T[:, :3, 3]
    a = np.eye(3)[np.argmin(np.abs(np.eye(3) @ up))]
    b1 = a - np.dot(a, up) * up
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(up, b1)
    H = np.stack([P @ b1, P @ b2], axis=1)
    H = H - H.mean(0)
    _, V = np.linalg.eigh(H.T @ H)
    e1 = V[0, 1] * b1 + V[1, 1] * b2
    e2 = np.cross(up, e1)
    c = P @ np.stack([e1, e2, up], axis=1)
    lo, hi = c.min(0), c.max(0)
    lo[:2] -= margin
    hi[:2] += margin
    z = T[:, :3, 2] / np.linalg.norm(T[:, :3, 2], axis=1, keepdims=True)
    x = T[:, :3, 0] / np.linalg.norm(T[:, :3, 0], axis=1, keepdims=True)
    y = T[:, :3, 1] / np.linalg.norm(T[:, :3, 1], axis=1, keepdims=True)
    elev = np.degrees(np.arcsin(np.clip(z @ up, -1, 1)))
    rolls = np.arctan2(-(x @ up), -(y @ up))
    return ViewVolume(up, e1, e2, lo, hi, (float(elev.min()), float(elev.max())), rolls)


def seen_free(points: np.ndarray, views, margin: float) -> np.ndarray:
    """(N,) bool: some view (T_world_cam (4, 4), depth (h, w) metres, K (3, 3)) saw the point as
    empty: in its image, in front of the measured surface by more than margin."""
    ok = np.zeros(len(points), bool)
    P = np.concatenate([points, np.ones((len(points), 1))], axis=1)
    for T, depth, K in views:
        h, w = depth.shape
        pc = P @ np.linalg.inv(T).T
        z = pc[:, 2]
        front = z > 0.05
        u = np.floor(K[0, 0] * pc[:, 0] / np.where(front, z, 1) + K[0, 2]).astype(np.int64)
        v = np.floor(K[1, 1] * pc[:, 1] / np.where(front, z, 1) + K[1, 2]).astype(np.int64)
        inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = np.zeros(len(points))
        d[inside] = depth[v[inside], u[inside]]
        ok |= inside & (d > 0) & (z < d - margin)
    return ok


def farthest_point_order(points: np.ndarray, rng: np.random.Generator):
    """Yields indices of points (N, 3) in farthest-point order from a seeded start."""
    n = len(points)
    if n == 0:
        return
    k = int(rng.integers(n))
    d = np.full(n, np.inf)
    for _ in range(n):
        yield k
        d = np.minimum(d, np.sum((points - points[k]) ** 2, axis=1))
        d[k] = -1.0
        k = int(np.argmax(d))
        if d[k] < 0:
            return


def nearest_walk(T: np.ndarray) -> np.ndarray:
    """Order poses (N, 4, 4) by a greedy nearest-pose walk from the first; returns the order."""
    left = list(range(1, len(T)))
    order = [0]
    while left:
        d = pose_distance(T[order[-1]][None], T[left])[0]
        order.append(left.pop(int(np.argmin(d))))
    return np.asarray(order)


@dataclass
class FreeSpaceRequest:
    """What the planner needs (picklable: it runs in a render process)."""

    frames: int
    clearance: float
    max_unobserved: float
    seed: int
    recorded: np.ndarray  # (N, 4, 4) training poses of the recording
    K_check: np.ndarray  # (3, 3) depth intrinsics at the check size
    check_size: tuple  # (width, height)
    surface: np.ndarray  # (S, 3) points on the twin's surface
    free_origin: np.ndarray
    free_pitch: float
    free_clearance: np.ndarray
    progress: bool = False


def plan_free_space(req: FreeSpaceRequest, render_depth) -> tuple[np.ndarray, dict]:
    """(frames, 4, 4) camera-to-world views and the planner's counts; render_depth(T, K) -> (h, w) depth."""
    from simloc.scene.build import FreeSpace

    rng = np.random.default_rng([req.seed, 0x5EE])
    vol = view_volume(req.recorded)
    free = FreeSpace(req.free_origin, req.free_pitch, req.free_clearance)
    pick = np.unique(np.linspace(0, len(req.recorded) - 1, min(CARVE_VIEWS, len(req.recorded))).astype(int))
    views = [(req.recorded[i], render_depth(req.recorded[i], req.K_check), req.K_check) for i in pick]
    shape = np.array(free.clearance.shape)
    idx = np.stack(np.nonzero(free.clearance >= req.clearance), axis=1)
    centres = free.origin + idx * free.pitch
    centres = centres[vol.contains(centres, pad=free.pitch / 2)]
    keep = seen_free(centres, views, free.pitch)
    centres = centres[keep]
    counts = {"grid_voxels": int(np.prod(shape)), "candidate_voxels": int(len(centres)),
              "carve_views": len(views)}
    if len(centres) == 0:
        raise SimlocError(f"--poses free-space: no free space at least --clearance {req.clearance} m from the twin "
                          f"inside the recording's camera volume that the recording saw as empty")
    el_lo, el_hi = vol.elevation_deg[0] - ANGLE_MARGIN, vol.elevation_deg[1] + ANGLE_MARGIN
    out, tried, dropped, passes, rejected = [], 0, 0, 0, 0
    bar = show_progress(total=req.frames, unit="view", desc="plan free-space views", disable=not req.progress)
    order: list[int] = []
    while len(out) < req.frames and passes < MAX_PASSES:
        # the first pass walks the farthest-point order; later ones (more views than free voxels) revisit it
        before = len(out)
        for k in (farthest_point_order(centres, rng) if passes == 0 else list(order)):
            if passes == 0:
                order.append(k)
            c = vol.clip((centres[k] + rng.uniform(-0.5, 0.5, 3) * free.pitch)[None])[0]  # somewhere in the voxel
            tried += 1
            T, r = _view_from(c, req, vol, (el_lo, el_hi), render_depth, rng)
            rejected += r
            if T is None:
                dropped += 1
                continue
            out.append(T)
            bar.update()
            if len(out) == req.frames:
                break
        passes += 1
        if len(out) == before:
            break
    bar.close()
    counts.update({"centres_tried": tried, "directions_rejected": rejected, "centres_dropped": dropped,
                   "views": len(out), "passes": passes, "volume_lo": vol.lo.round(4).tolist(),
                   "volume_hi": vol.hi.round(4).tolist(), "up": vol.up.round(6).tolist(),
                   "elevation_deg": [round(el_lo, 2), round(el_hi, 2)]})
    if len(out) < req.frames:
        raise SimlocError(f"--poses free-space: only {len(out)} of --frames {req.frames} views pass ({tried} tries "
                          f"over {len(centres)} free centres in {passes} passes, {dropped} without a view direction "
                          f"whose unobserved share is within --max-unobserved {req.max_unobserved}); ask for fewer "
                          f"frames, a smaller --clearance or a larger --max-unobserved")
    return np.stack(out), counts


def _view_from(c: np.ndarray, req: FreeSpaceRequest, vol: ViewVolume, elevation: tuple, render_depth, rng):
    """A view from centre c at a surface point within TARGET_RANGE and the elevation range whose
    unobserved share passes, and the number of rejected directions; None after DIRECTION_TRIES
    rejections (or when c is too near a surface)."""
    from simloc.scene.build import FreeSpace

    free = FreeSpace(req.free_origin, req.free_pitch, req.free_clearance)
    if free.clearance_at(c[None])[0] < req.clearance:
        return None, 0
    v = req.surface - c
    dist = np.linalg.norm(v, axis=1)
    elev = np.degrees(np.arcsin(np.clip((v @ vol.up) / np.maximum(dist, 1e-9), -1, 1)))
    ok = np.nonzero((dist >= TARGET_RANGE[0]) & (dist <= TARGET_RANGE[1])
                    & (elev >= elevation[0]) & (elev <= elevation[1]))[0]
    tries = DIRECTION_TRIES if len(ok) else 0
    for k in range(tries):
        target = req.surface[ok[rng.integers(len(ok))]]
        T = look_at(c, target, up=vol.up, roll=float(vol.rolls[rng.integers(len(vol.rolls))]))
        if np.mean(render_depth(T, req.K_check) <= 0) <= req.max_unobserved:
            return T, k
    return None, tries


def split_sequences(T: np.ndarray, per_sequence: int = SEQUENCE_FRAMES) -> list[np.ndarray]:
    """Consecutive blocks of at most per_sequence views, each ordered by a nearest-pose walk."""
    n = int(np.ceil(len(T) / per_sequence))
    blocks = np.array_split(T, n)
    return [b[nearest_walk(b)] for b in blocks]


def sequence_sizes(frames: int, per_sequence: int = SEQUENCE_FRAMES) -> list[int]:
    n = int(np.ceil(frames / per_sequence))
    return [len(b) for b in np.array_split(np.arange(frames), n)]


def floor_plan_png(surface: np.ndarray, recorded: dict, views: np.ndarray, twin_name: str = "twin") -> bytes:
    """The views (centres and view directions) over the twin's floor plan (its surface points seen
    from above, in the recording's horizontal frame) with the recording's trajectories; PNG bytes."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    allT = np.concatenate(list(recorded.values()))
    vol = view_volume(allT)
    fig, ax = plt.subplots(figsize=(9, 8))
    S = vol.coords(surface)
    ax.hist2d(S[:, 0], S[:, 1], bins=160, cmap="Greys", cmin=1, vmax=np.percentile(np.histogram2d(
        S[:, 0], S[:, 1], bins=160)[0], 99.5))
    V = vol.coords(views[:, :3, 3])
    D = vol.coords(views[:, :3, 2])
    ax.quiver(V[:, 0], V[:, 1], D[:, 0], D[:, 1], color="tab:orange", angles="xy", scale_units="xy", scale=6,
              width=0.002, alpha=0.8)
    ax.plot(V[:, 0], V[:, 1], ".", color="tab:orange", ms=3, label=f"{len(views)} new views (centre, direction)")
    for k, (s, T) in enumerate(sorted(recorded.items())):
        P = vol.coords(T[:, :3, 3])
        ax.plot(P[:, 0], P[:, 1], "-", lw=1.2, color=plt.cm.tab10(k % 10 if k % 10 != 1 else 9),
                label=f"recording, sequence {s} ({len(T)} poses)")
    lo, hi = vol.lo, vol.hi
    ax.plot([lo[0], hi[0], hi[0], lo[0], lo[0]], [lo[1], lo[1], hi[1], hi[1], lo[1]], "--", color="tab:blue",
            lw=1, label=f"camera volume (recorded bounds + {VOLUME_MARGIN:.1f} m)")
    ax.set_aspect("equal")
    ax.set_xlabel("m (horizontal, along the recording's main direction)")
    ax.set_ylabel("m (horizontal)")
    ax.set_title(f"{twin_name}: floor plan (twin surface seen from above), recorded heights "
                 f"{lo[2]:.2f} to {hi[2]:.2f} m")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()
