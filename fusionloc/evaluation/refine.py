"""Depth-based pose refinement (`--refine icp`): align a frame's back-projected depth to a map
of the scene with Open3D's point-to-plane ICP, starting from the regressed pose.

The map is a mesh or point cloud file (`--map MAP.ply`, e.g. the mesh of `simloc reconstruct`
on the training split), or, without one, a point map built here from the training frames'
depth and poses (voxel-downsampled). Frames are back-projected with the dataset's depth
intrinsics (the poses are those of the depth camera), every `pixel_stride`-th pixel,
voxel-downsampled, then registered at three scales (correspondence distances 0.4, 0.15 and
0.05 m by default; DESIGN.md §7). A frame counts as converged when the ICP fitness (share of
frame points with a map point within the last distance) reaches `fitness_min`; where it does
not, the refined pose is the regressed one (what a real system falls back to).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fusionloc.data.poses import pose_to_tq
from fusionloc.errors import ConfigError
from simloc.format import PinholeIntrinsics, world_frame_of
from simloc.format.progress import progress as show_progress

REFINE_METHODS = ("icp",)


@dataclass
class IcpConfig:
    """Point-to-plane ICP settings (metres). map_voxel_m: map point spacing; frame_voxel_m:
    frame point spacing; distances_m / iterations: one ICP per scale, coarse to fine."""

    map_voxel_m: float = 0.02
    frame_voxel_m: float = 0.03
    distances_m: tuple[float, ...] = (0.4, 0.15, 0.05)
    iterations: tuple[int, ...] = (20, 15, 10)
    fitness_min: float = 0.6
    pixel_stride: int = 2
    max_depth_m: float = 6.0
    map_frames: int = 300  # training frames back-projected into a map built without --map

    def __post_init__(self):
        if len(self.distances_m) != len(self.iterations) or not self.distances_m:
            raise ConfigError("icp: distances_m and iterations need one entry per scale")
        if min(self.map_voxel_m, self.frame_voxel_m, *self.distances_m) <= 0 or self.pixel_stride < 1:
            raise ConfigError("icp: voxel sizes, distances and pixel_stride must be positive")


def _o3d():
    try:
        import open3d as o3d
    except ImportError as e:  # pragma: no cover - the dependency is pinned
        raise ConfigError(f"--refine icp needs Open3D (pip install open3d-cpu==0.19.0): {e}") from None
    return o3d


def _point_cloud(points: np.ndarray):
    o3d = _o3d()
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64))
    return pc


def frame_points(depth_m: np.ndarray, intr: PinholeIntrinsics, stride: int = 1,
                 max_depth_m: float = np.inf) -> np.ndarray:
    """(H, W) float32 metres (0 = invalid) -> (M, 3) float64 camera-frame points (OpenCV) of
    every `stride`-th valid pixel, pixel (u, v) at x = (u - cx) z / fx (fusionloc's convention)."""
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"expected an (H, W) depth map, got shape {d.shape}")
    v, u = np.mgrid[0:d.shape[0]:stride, 0:d.shape[1]:stride]
    z = d[v, u]
    ok = (z > 0) & np.isfinite(z) & (z <= max_depth_m)
    z, u, v = z[ok], u[ok], v[ok]
    return np.stack([(u - intr.cx) * z / intr.fx, (v - intr.cy) * z / intr.fy, z], axis=1)


class PointMap:
    """The scene map as an Open3D point cloud with normals, one copy per ICP scale."""

    def __init__(self, points_world: np.ndarray, cfg: IcpConfig, normals: np.ndarray | None = None,
                 source: str = ""):
        o3d = _o3d()
        if len(points_world) < 100:
            raise ConfigError(f"icp map {source or ''}: only {len(points_world)} points; need a scene map")
        pc = _point_cloud(points_world)
        if normals is not None:
            pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
        pc = pc.voxel_down_sample(cfg.map_voxel_m)
        if not pc.has_normals():
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * cfg.map_voxel_m, max_nn=30))
        self.cfg = cfg
        self.source = source
        self.cloud = pc
        # coarse scales match against a coarser map: same answer, smaller k-d trees
        self.levels = []
        for dist in cfg.distances_m:
            vox = max(cfg.map_voxel_m, dist / 5.0)
            self.levels.append(pc if vox <= cfg.map_voxel_m * 1.01 else pc.voxel_down_sample(vox))

    def __len__(self) -> int:
        return len(self.cloud.points)

    def save(self, path: str | Path) -> None:
        o3d = _o3d()
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.ply")
        if not o3d.io.write_point_cloud(str(tmp), self.cloud):
            raise OSError(f"{path}: could not write the point map")
        tmp.replace(path)

    @classmethod
    def from_file(cls, path: str | Path, cfg: IcpConfig) -> PointMap:
        """A mesh (sampled on its surface, with its normals) or a point cloud (.ply, .pcd, ...)."""
        o3d = _o3d()
        p = Path(path)
        if p.is_dir():
            raise ConfigError(f"--map {p}: is a folder; expected a mesh or point cloud file (.ply, .pcd, .obj, ...)")
        if not p.is_file():
            raise ConfigError(f"--map {p}: file not found")
        if p.suffix.lower() == ".ply":  # RPly prints its own complaint about a bad header: refuse it first
            with open(p, "rb") as f:
                if f.read(4).rstrip() != b"ply":
                    raise ConfigError(f"--map {p}: not a PLY file (it does not start with 'ply'); expected a mesh "
                                      f"or point cloud")
        level = o3d.utility.get_verbosity_level()
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # a bad file: our one line, not its
        try:
            mesh = o3d.io.read_triangle_mesh(str(p))
            pc = None if len(mesh.triangles) > 0 else o3d.io.read_point_cloud(str(p))
        finally:
            o3d.utility.set_verbosity_level(level)
        if len(mesh.triangles) > 0:
            mesh.compute_triangle_normals()
            n = int(min(5e6, max(1e4, 4 * mesh.get_surface_area() / cfg.map_voxel_m**2)))
            pc = mesh.sample_points_uniformly(number_of_points=n, use_triangle_normal=True)
        elif len(pc.points) == 0:
            raise ConfigError(f"--map {p}: no triangles and no points (expected a mesh or point cloud)")
        normals = np.asarray(pc.normals) if pc.has_normals() else None
        return cls(np.asarray(pc.points), cfg, normals, source=str(p.resolve()))

    @classmethod
    def from_frames(cls, reader, cfg: IcpConfig, progress: bool = False) -> PointMap:
        """Back-project up to cfg.map_frames evenly spaced frames of `reader` (its depth and
        T_world_cam) into one voxel-downsampled world point map."""
        n = len(reader)
        idx = np.unique(np.linspace(0, n - 1, min(n, cfg.map_frames)).round().astype(int))
        intr = reader.rig.depth
        acc = None
        chunk = []
        it = idx
        if progress:
            it = show_progress(idx, desc="icp map", unit="frame")
        for k, i in enumerate(it):
            fr = reader.read(int(i))
            P = frame_points(fr.depth, intr, cfg.pixel_stride, cfg.max_depth_m)
            T = fr.T_world_cam
            chunk.append(P @ T[:3, :3].T + T[:3, 3])
            if len(chunk) == 20 or k == len(idx) - 1:
                pc = _point_cloud(np.concatenate(chunk)).voxel_down_sample(cfg.map_voxel_m)
                acc = pc if acc is None else (acc + pc).voxel_down_sample(cfg.map_voxel_m)
                chunk = []
        src = f"{reader.root} ({reader.split} split, {len(idx)} frames, {cfg.map_voxel_m:g} m voxels)"
        return cls(np.asarray(acc.points), cfg, source=src)


@dataclass
class IcpResult:
    T_world_cam: np.ndarray  # (4, 4) refined (the initial pose where not converged)
    fitness: float
    rmse_m: float
    converged: bool


def refine_pose(pmap: PointMap, depth_m: np.ndarray, intr: PinholeIntrinsics,
                T_world_cam_init: np.ndarray) -> IcpResult:
    """Point-to-plane ICP of the frame's depth against the map from T_world_cam_init."""
    o3d = _o3d()
    cfg = pmap.cfg
    reg = o3d.pipelines.registration
    T0 = np.asarray(T_world_cam_init, dtype=np.float64)
    if T0.shape != (4, 4):
        raise ValueError(f"T_world_cam_init must be (4, 4), got {T0.shape}")
    P = frame_points(depth_m, intr, cfg.pixel_stride, cfg.max_depth_m)
    if len(P) < 50:
        return IcpResult(T0.copy(), 0.0, float("nan"), False)
    src = _point_cloud(P).voxel_down_sample(cfg.frame_voxel_m)
    P = np.asarray(src.points)
    T = T0
    res = None
    est = reg.TransformationEstimationPointToPlane()
    for level, dist, iters in zip(pmap.levels, cfg.distances_m, cfg.iterations):
        # only the map near the frame can match: crop it to the frame's box grown by the search
        # distance (the k-d tree Open3D builds per call is then small)
        Pw = P @ T[:3, :3].T + T[:3, 3]
        box = o3d.geometry.AxisAlignedBoundingBox(Pw.min(0) - 2 * dist, Pw.max(0) + 2 * dist)
        target = level.crop(box)
        if len(target.points) < 10:
            return IcpResult(T0.copy(), 0.0, float("nan"), False)
        res = reg.registration_icp(src, target, dist, T, est,
                                   reg.ICPConvergenceCriteria(max_iteration=int(iters)))
        T = np.asarray(res.transformation)
    converged = bool(res.fitness >= cfg.fitness_min)
    return IcpResult(T.copy() if converged else T0.copy(), float(res.fitness), float(res.inlier_rmse),
                     converged)


REFINED_COLUMNS = ["tx_refined", "ty_refined", "tz_refined", "qw_refined", "qx_refined", "qy_refined",
                   "qz_refined", "translation_error_refined_m", "rotation_error_refined_deg",
                   "refine_fitness", "refine_converged"]


def refine_predictions(pmap: PointMap, reader, indices, T_pred: np.ndarray, progress: bool = False) -> dict:
    """Refine each predicted pose T_pred[k] (N, 4, 4) of frame reader[indices[k]].

    Returns t_ref (N, 3), q_ref (N, 4), fitness (N,), rmse (N,), converged (N,) bool and
    seconds (N,) and cpu_seconds (N,): the wall and CPU time (all threads of this process) of
    the ICP alone (refine_pose), without reading the frame."""
    out = {"t_ref": [], "q_ref": [], "fitness": [], "rmse": [], "converged": [], "seconds": [],
           "cpu_seconds": []}
    it = range(len(indices))
    if progress:
        it = show_progress(it, desc="icp", unit="frame")
    for k in it:
        fr = reader.read(int(indices[k]))
        t0, c0 = time.perf_counter(), time.process_time()
        r = refine_pose(pmap, fr.depth, reader.rig.depth, T_pred[k])
        out["seconds"].append(time.perf_counter() - t0)
        out["cpu_seconds"].append(time.process_time() - c0)
        t, q = pose_to_tq(r.T_world_cam)
        out["t_ref"].append(t)
        out["q_ref"].append(q)
        out["fitness"].append(r.fitness)
        out["rmse"].append(r.rmse_m)
        out["converged"].append(r.converged)
    return {k: np.asarray(v) for k, v in out.items()}


def check_map_world_frame(map_path: str | Path, data_root: str | Path) -> None:
    """Refuse a twin map (a mesh with simloc reconstruct's TWIN.json beside it) whose world frame is
    not --data's: ICP would move every pose into another scene's frame. Other maps name no frame."""
    desc = Path(map_path).with_suffix(".json")
    if not desc.is_file():
        return
    try:
        info = json.loads(desc.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"--map {map_path}: cannot read its twin description {desc} ({e})") from None
    if not isinstance(info, dict) or info.get("format") != "simloc-twin":
        return
    if not isinstance(info.get("world_frame"), str):
        return
    want = world_frame_of(data_root)
    if info["world_frame"] != want:
        raise ConfigError(f"--map {map_path}: a twin in world frame {info['world_frame']!r} ({desc.name}), but --data "
                          f"{data_root} is in {want!r}; ICP needs a map of the same scene and frame (reconstruct "
                          f"one from --data's training split)")


def load_or_build_map(map_path: str | None, data_root: str | Path, cfg: IcpConfig, out_dir: Path | None,
                      progress: bool = False) -> PointMap:
    """--map FILE, or a point map of the training frames (saved as OUT/icp_map.ply)."""
    if map_path:
        return PointMap.from_file(map_path, cfg)
    from fusionloc.data.reader import SevenScenesReader

    reader = SevenScenesReader(data_root, "train", load_color=False)
    pmap = PointMap.from_frames(reader, cfg, progress)
    if out_dir is not None:
        pmap.save(Path(out_dir) / "icp_map.ply")
    return pmap


def icp_config_dict(cfg: IcpConfig) -> dict:
    return asdict(cfg)


def success_precision(t_err_m, r_err_deg, max_t_m: float = 0.05, max_r_deg: float = 5.0) -> dict:
    """How precise ICP is where it succeeded: the median errors over the frames whose refined pose
    is within 5 cm and 5 deg of the truth (None when there is none). ICP either locks on or not, so
    the median over all frames jumps between millimetres and the regressor's own error with the
    success share; this one follows the depth quality. Read it beside refined_within_5cm_5deg."""
    t, r = np.asarray(t_err_m, float), np.asarray(r_err_deg, float)
    ok = (t <= max_t_m) & (r <= max_r_deg)
    return {"refined_success_median_translation_m": float(np.median(t[ok])) if ok.any() else None,
            "refined_success_median_rotation_deg": float(np.median(r[ok])) if ok.any() else None}


def refine_eval(method: str, map_path: str | None, root: str | Path, reader, res: dict, out_dir: Path,
                init: str, progress: bool = False, pmap: PointMap | None = None
                ) -> tuple[list[str], list[list[str]], dict]:
    """`fusionloc eval --refine icp`: refine every predicted pose of `res` (predict_dataset's
    output over `reader`). Returns the extra predictions.csv columns, their cells per row and
    the metrics.json additions (refined_* errors, refine_converged, refine). pmap: the map of
    `map_path`, when the caller loaded it already."""
    from fusionloc.data.poses import tq_to_pose
    from fusionloc.evaluation.metrics import rotation_error_deg, summarize_errors, translation_error

    if method not in REFINE_METHODS:
        raise ConfigError(f"--refine {method!r}: expected one of {', '.join(REFINE_METHODS)}")
    cfg = IcpConfig() if pmap is None else pmap.cfg
    pmap = pmap or load_or_build_map(map_path, root, cfg, out_dir, progress)
    depth_reader = reader.subset(list(range(len(reader))))
    depth_reader.load_color = False
    T_pred = np.stack([tq_to_pose(t, q) for t, q in zip(res["t_pred"], res["q_pred"])])
    r = refine_predictions(pmap, depth_reader, res["index"], T_pred, progress)
    t_err = translation_error(r["t_ref"], res["t_true"])
    r_err = rotation_error_deg(r["q_ref"], res["q_true"])
    rows = [[*(f"{v:.6f}" for v in r["t_ref"][k]), *(f"{v:.6f}" for v in r["q_ref"][k]),
             f"{t_err[k]:.6f}", f"{r_err[k]:.4f}", f"{r['fitness'][k]:.4f}", str(int(r["converged"][k]))]
            for k in range(len(t_err))]
    summary = summarize_errors(t_err, r_err)
    metrics = {f"refined_{k}": v for k, v in summary.items() if k != "frames"}
    metrics["refine_converged"] = float(np.mean(r["converged"]))
    # the ICP alone per frame (reading the frame and building the map not counted): wall time, and
    # CPU time (on one thread, the time on one core however loaded the machine is)
    metrics["refine_ms_per_frame"] = float(1e3 * np.mean(r["seconds"]))
    metrics["refine_cpu_ms_per_frame"] = float(1e3 * np.mean(r["cpu_seconds"]))
    metrics.update(success_precision(t_err, r_err))
    metrics["refine"] = {"method": method, "map": pmap.source, "map_points": len(pmap), "init": init,
                         "fitness_threshold": cfg.fitness_min, "config": icp_config_dict(cfg),
                         "not_converged": "refined pose = regressed pose"}
    return REFINED_COLUMNS, rows, metrics
