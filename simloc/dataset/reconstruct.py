"""Digital twins: TSDF fusion of a dataset's RGB-D frames into a coloured triangle mesh in the
dataset's own world frame (`simloc reconstruct`), written as PLY with a `TWIN.json` beside it.

Fusion is Open3D's `ScalableTSDFVolume` (open3d-cpu 0.19.0, pinned: 0.20.0 integrates
nothing). Depth is the dataset's depth PNG (millimetres, 0 and 65535 invalid), poses are the
depth camera's camera-to-world. Colour comes from the colour camera: registered rigs use the
colour image as it is; otherwise every depth pixel is moved into the colour camera with
camera.json's `T_color_depth` and colour intrinsics (the real 7-Scenes rig when there is no
camera.json) and the colour is sampled there. Pixel centres are at (u + 0.5, v + 0.5), as in the
renderer; Open3D's are at (u, v), so its principal point is shifted by half a pixel.

Open3D is imported lazily, in the process that fuses: it runs beside torch and beside
pyrender/OSMesa in one process in either import order (tests/simloc/test_reconstruct.py).
"""

from __future__ import annotations

import datetime
import os
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh

import simloc
from simloc.errors import ParameterError, SimlocError
from simloc.format import (
    CameraRig,
    DatasetFormatError,
    FrameRef,
    atomic_write_bytes,
    atomic_write_json,
    list_sequence_frames,
    manifest_or_none,
    read_color,
    read_depth_png,
    read_pose,
    read_rig,
    sequence_dir_name,
    split_sequences,
)
from simloc.format.manifest import world_frame_from_manifest
from simloc.format.progress import progress as show_progress
from simloc.geometry import invert_rigid
from simloc.scene.meshes import TWIN_FORMAT, TWIN_PLY_COMMENT, twin_json_path

DEFAULT_MAX_TRIANGLES = 400_000  # a room-sized twin then renders at 25 frames/s at 640x480 (BENCHMARKS.md)
SPLITS = ("train", "test", "all")
MAX_VOXEL_M = 0.5  # a coarser TSDF resolves no room-scale surface
BYTES_PER_VOXEL = 20  # Open3D's coloured TSDF voxel: tsdf, weight and RGB as floats
TSDF_BLOCK = 16  # voxels along a side of one of ScalableTSDFVolume's blocks (its volume_unit_resolution)


@dataclass
class ReconstructConfig:
    data: str
    out: str
    split: str = "train"
    voxel_size: float = 0.01  # metres
    trunc: float = 0.04  # TSDF truncation distance, metres
    every: int = 1  # fuse every N-th frame
    max_depth: float = 4.0  # metres; farther depth is ignored
    max_triangles: int = DEFAULT_MAX_TRIANGLES  # 0 = keep every triangle
    force: bool = False
    progress: bool = True


def check_config(cfg: ReconstructConfig) -> None:
    if cfg.split not in SPLITS:
        raise ParameterError(f"--split {cfg.split!r}: expected one of {', '.join(SPLITS)}")
    for flag, v in (("--voxel-size", cfg.voxel_size), ("--trunc", cfg.trunc), ("--max-depth", cfg.max_depth)):
        if not (np.isfinite(v) and v > 0):
            raise ParameterError(f"{flag} {v}: expected a positive number of metres")
    if cfg.voxel_size > MAX_VOXEL_M:
        raise ParameterError(f"--voxel-size {cfg.voxel_size}: expected at most {MAX_VOXEL_M} m (a coarser grid "
                             f"resolves no surface of a room; 0.01 is the default)")
    if cfg.trunc < 2 * cfg.voxel_size:
        raise ParameterError(f"--trunc {cfg.trunc}: expected at least twice --voxel-size ({cfg.voxel_size}) "
                             f"so that a surface falls between voxels of opposite sign")
    if cfg.every < 1:
        raise ParameterError(f"--every {cfg.every}: expected a positive integer")
    if cfg.max_triangles < 0:
        raise ParameterError(f"--max-triangles {cfg.max_triangles}: expected 0 (no limit) or a positive count")


def check_output(out: Path, force: bool) -> None:
    """Refuse an output that is not a .ply file path in a writable folder, or exists (without force)."""
    if out.suffix.lower() != ".ply":
        raise SimlocError(f"--out {out}: expected a .ply file name (the twin is written as PLY)")
    if out.is_dir():
        raise SimlocError(f"--out {out} is a folder; expected a .ply file name")
    for p in (out, twin_json_path(out)):
        if p.exists() and not force:
            raise SimlocError(f"{p} exists; use --force to replace it")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe = out.parent / f".{out.name}.write-test.tmp"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise SimlocError(f"--out {out}: folder {out.parent} is not writable ({e.strerror or e})") from None


def available_memory() -> int:
    """Bytes of memory available to a new allocation (MemAvailable on Linux, else physical memory)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (OSError, ValueError, AttributeError):
        return 1 << 62


def observed_box(refs: list[FrameRef], poses: list[np.ndarray], rig: CameraRig, max_depth: float,
                 samples: int = 20, stride: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) world box of the depth seen by up to `samples` evenly spaced frames (every
    `stride`-th pixel, depth within max_depth); the camera centres' box when none is valid."""
    pick = np.unique(np.linspace(0, len(refs) - 1, min(samples, len(refs))).round().astype(int))
    d = rig.depth
    pts = [np.array([T[:3, 3] for T in poses])]
    for k in pick:
        try:
            z = read_depth_png(refs[k].depth_path, rig.depth_scale)[::stride, ::stride]
        except (OSError, DatasetFormatError):
            continue  # reported by the fusion itself
        v, u = np.nonzero((z > 0) & (z <= max_depth))
        if not len(u):
            continue
        zz = z[v, u].astype(np.float64)
        X = np.stack([(u * stride + 0.5 - d.cx) / d.fx * zz, (v * stride + 0.5 - d.cy) / d.fy * zz, zz], 1)
        pts.append(X @ poses[k][:3, :3].T + poses[k][:3, 3])
    P = np.concatenate(pts)
    return P.min(0), P.max(0)


def estimate_voxels(cfg: ReconstructConfig, box: tuple[np.ndarray, np.ndarray]) -> float:
    """An estimate of the TSDF voxels fusion allocates. Open3D's ScalableTSDFVolume stores whole
    blocks of TSDF_BLOCK^3 voxels wherever a truncation band passes; the surface is taken as large
    as the faces of the box the frames see, the band as 1 + 2 trunc / block side blocks thick, and
    every block counted twice (on an 80x60 render of room, 20 frames, at 10, 4 and 1 mm voxels the
    estimate was 0.8x, 1.7x and 3.1x the memory fusion took); never more than fill the box."""
    ext = np.asarray(box[1]) - np.asarray(box[0]) + 2 * cfg.trunc
    area = 2 * (ext[0] * ext[1] + ext[1] * ext[2] + ext[0] * ext[2])
    side = TSDF_BLOCK * cfg.voxel_size
    blocks = 2.0 * area / side**2 * (1.0 + 2.0 * cfg.trunc / side)
    return float(min(np.prod(np.ceil(ext / side) + 1), blocks) * TSDF_BLOCK**3)


def check_memory(cfg: ReconstructConfig, box) -> None:
    """Refuse a TSDF grid that would not fit in memory, before fusing (std::bad_alloc otherwise)."""
    need = estimate_voxels(cfg, box) * BYTES_PER_VOXEL
    have = available_memory()
    if need > 0.8 * have:
        raise ParameterError(f"--voxel-size {cfg.voxel_size:g} with --trunc {cfg.trunc:g}: the TSDF of this scene "
                             f"needs about {need / 2**30:.3g} GiB and {have / 2**30:.1f} GiB of memory are available; "
                             f"use a coarser --voxel-size (0.01 m is the default) or a smaller --trunc / --max-depth")


def list_frames(root: Path, split: str, every: int) -> list[FrameRef]:
    """Every `every`-th frame of each sequence of `split` (counted per sequence, from frame 0)."""
    refs = []
    for seq in split_sequences(root, split):
        d = root / sequence_dir_name(seq)
        if not d.is_dir():
            raise DatasetFormatError(f"{d}: sequence folder not found (listed in the {split} split of {root})")
        refs += list_sequence_frames(d, seq)[::every]
    if not refs:
        raise SimlocError(f"{root}: no frames in the {split} split")
    return refs


class ColorToDepth:
    """Colour per depth pixel: a pure function of (depth, colour image, rig).

    Registered rigs return the colour image itself (it must have the depth image's size).
    Otherwise depth pixel (u, v) with depth z goes to X_depth = z K_d^-1 (u + .5, v + .5, 1),
    X_color = T_color_depth X_depth, and is coloured by the colour image (bilinear) at its
    projection; pixels that fall outside the colour image get depth 0 (not fused).
    """

    def __init__(self, rig: CameraRig, width: int, height: int):
        self.rig, self.width, self.height = rig, width, height
        if not rig.registered:
            # X_color = z (R r) + t with r = K_d^-1 (u + .5, v + .5, 1): R r is fixed per pixel, so a
            # frame costs one multiply-add per coordinate (about 2x faster than rotating z r per frame:
            # benchmarks/reconstruct.py --parts colour)
            u, v = np.meshgrid(np.arange(width, dtype=np.float64) + 0.5, np.arange(height, dtype=np.float64) + 0.5)
            rx = (u - rig.depth.cx) / rig.depth.fx
            ry = (v - rig.depth.cy) / rig.depth.fy
            T = np.asarray(rig.T_color_depth, np.float64)
            R = T[:3, :3]
            self.ray = [(R[i, 0] * rx + R[i, 1] * ry + R[i, 2]).astype(np.float32) for i in range(3)]
            self.t = T[:3, 3].astype(np.float32)

    def __call__(self, depth: np.ndarray, color: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """depth (H, W) float32 metres, color (h, w, 3) uint8 -> (depth, colour (H, W, 3) uint8)."""
        if self.rig.registered:
            return depth, color
        (ax, ay, az), t, c = self.ray, self.t, self.rig.color
        zc = az * depth + t[2]
        with np.errstate(divide="ignore", invalid="ignore"):  # zc = 0 (no depth, t_z = 0): inf and nan, left out below
            inv = np.float32(1.0) / zc
            mx = (ax * depth + t[0]) * inv  # cv2.remap: pixel centres at integers
            mx *= np.float32(c.fx)
            mx += np.float32(c.cx - 0.5)
            my = (ay * depth + t[1]) * inv
            my *= np.float32(c.fy)
            my += np.float32(c.cy - 0.5)
        h, w = color.shape[:2]
        outside = ~((depth > 0) & (zc > 1e-6) & (mx >= -0.5) & (mx <= w - 0.5) & (my >= -0.5) & (my <= h - 0.5))
        mx[outside], my[outside] = -10.0, -10.0
        out = cv2.remap(color, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        depth = depth.astype(np.float32, copy=True)
        depth[outside] = 0.0
        return depth, out


def _load(ref: FrameRef, T_world_cam: np.ndarray, rig: CameraRig, to_depth: ColorToDepth | None = None) -> tuple:
    """(depth metres, colour, T_world_cam) of one frame, checked against the rig; with `to_depth`,
    already carried into the depth camera (ColorToDepth), so that this work runs in the loader
    threads beside fusion rather than in fusion's own thread."""
    depth = read_depth_png(ref.depth_path, rig.depth_scale)
    if depth.shape != (rig.height, rig.width):
        raise DatasetFormatError(f"{ref.depth_path}: depth image is {depth.shape[1]}x{depth.shape[0]}, "
                                 f"expected {rig.width}x{rig.height} (camera.json)")
    color = read_color(ref.color_path)
    if rig.registered and color.shape[:2] != depth.shape:
        raise DatasetFormatError(f"{ref.color_path}: colour image is {color.shape[1]}x{color.shape[0]} but the rig "
                                 f"is registered to the {rig.width}x{rig.height} depth image")
    if to_depth is not None:
        depth, color = to_depth(depth, color)
    return depth, color, T_world_cam


OMP_VARIABLES = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")
BUSY_CORES = 0.5  # cores kept busy by other processes from which on idle OpenMP threads sleep


def _gomp_loaded() -> bool:
    """Whether GNU OpenMP is already loaded in this process (it reads its settings once, when it loads)."""
    try:
        return "libgomp" in Path("/proc/self/maps").read_text()
    except OSError:
        return False


def _cpu_times() -> tuple[float, float] | None:
    try:
        f = [float(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    return f[3] + (f[4] if len(f) > 4 else 0.0), sum(f)  # (idle + iowait, all)


def busy_cores(sample_s: float = 0.25) -> float | None:
    """How many cores other processes keep busy now: the machine's non-idle share over sample_s
    (this process sleeps meanwhile) times the core count; None where /proc/stat cannot be read."""
    a = _cpu_times()
    time.sleep(sample_s)
    b = _cpu_times()
    if a is None or b is None or b[1] <= a[1]:
        return None
    return (1.0 - (b[0] - a[0]) / (b[1] - a[1])) * (os.cpu_count() or 1)


def import_open3d():
    """Import Open3D with an OpenMP wait policy that suits the machine now, unless the user set
    OMP_WAIT_POLICY or GOMP_SPINCOUNT.

    Open3D's TSDF integration opens several short OpenMP parallel regions per frame. With every core
    free, idle threads that spin (libgomp's default) are fastest: sleeping ones (PASSIVE) cost a wake-up
    per region, a third of the speed (BENCHMARKS.md). When another process keeps a core busy, a
    spinning thread takes the core its working sibling waits for, and fusion collapsed (0.08 against
    2.2 frames/s sleeping, benchmarks/reconstruct.py). So when other processes keep at least
    BUSY_CORES cores busy as Open3D loads, simloc sets OMP_WAIT_POLICY=PASSIVE; otherwise it leaves
    OpenMP's default. A load that starts after Open3D loaded is not seen. The setting must be in
    the environment before libgomp loads; when it is already loaded, nothing changes."""
    if not any(k in os.environ for k in OMP_VARIABLES) and not _gomp_loaded():
        busy = busy_cores()
        if busy is not None and busy >= BUSY_CORES:
            os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    import open3d

    return open3d


def fuse_frames(frames, rig: CameraRig, voxel_size: float, trunc: float, max_depth: float, progress=None,
                registered: bool = False, depth_sampling_stride: int = 4, volume_unit_resolution: int = 16):
    """TSDF-fuse (depth, colour, T_world_cam) triples; returns (open3d TriangleMesh, frames with valid depth).

    frames: iterable of (depth (H, W) float32 metres, colour (h, w, 3) uint8, (4, 4) T_world_cam);
    registered: the colour is already the depth camera's (ColorToDepth applied, e.g. by _load);
    progress: called once per frame; depth_sampling_stride: Open3D's, every how many pixels decide
    which volume units a frame touches (4, Open3D's default, is what `simloc reconstruct` uses);
    volume_unit_resolution: voxels along a volume unit's side (16, Open3D's default and simloc's;
    benchmarks/reconstruct.py --parts stride measures other strides and units).
    """
    import_open3d()
    import open3d as o3d

    integ = o3d.pipelines.integration
    vol = integ.ScalableTSDFVolume(voxel_length=float(voxel_size), sdf_trunc=float(trunc),
                                   color_type=integ.TSDFVolumeColorType.RGB8,
                                   volume_unit_resolution=int(volume_unit_resolution),
                                   depth_sampling_stride=int(depth_sampling_stride))
    d = rig.depth  # Open3D's pixel centres are at integer coordinates
    K = o3d.camera.PinholeCameraIntrinsic(rig.width, rig.height, d.fx, d.fy, d.cx - 0.5, d.cy - 0.5)
    to_depth = None if registered else ColorToDepth(rig, rig.width, rig.height)
    with_depth = 0
    for depth, color, T_world_cam in frames:
        if to_depth is not None:
            depth, color = to_depth(depth, color)
        valid = (depth > 0) & (depth <= max_depth)
        if valid.any():
            with_depth += 1
            rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
                o3d.geometry.Image(np.ascontiguousarray(color)), o3d.geometry.Image(np.ascontiguousarray(depth)),
                depth_scale=1.0, depth_trunc=float(max_depth), convert_rgb_to_intensity=False)
            vol.integrate(rgbd, K, invert_rigid(T_world_cam))
        if progress is not None:
            progress()
    return vol.extract_triangle_mesh(), with_depth


def decimate(mesh, max_triangles: int):
    """Quadric decimation (Open3D) to at most `max_triangles` triangles; vertex colours kept."""
    if max_triangles and len(mesh.triangles) > max_triangles:
        mesh = mesh.simplify_quadric_decimation(int(max_triangles))
    mesh.remove_degenerate_triangles()
    mesh.remove_unreferenced_vertices()
    return mesh


def mesh_to_ply_bytes(vertices: np.ndarray, faces: np.ndarray, colors01: np.ndarray) -> bytes:
    """Binary PLY of a mesh with uchar vertex colours (what trimesh and Open3D both read)."""
    rgba = np.concatenate([np.clip(np.rint(colors01 * 255), 0, 255), np.full((len(colors01), 1), 255)], 1)
    tm = trimesh.Trimesh(vertices, faces, vertex_colors=rgba.astype(np.uint8), process=False)
    data = tm.export(file_type="ply", encoding="binary")
    magic, fmt, rest = data.split(b"\n", 2)  # "ply", "format ...", then a comment naming the file a twin
    return b"\n".join([magic, fmt, TWIN_PLY_COMMENT, rest])


def prefetch(pool: ThreadPoolExecutor, fn, items, ahead: int = 8):
    """fn(item) for every item, in order, computed by `pool` at most `ahead` items in advance (not
    all at once, as Executor.map would: decoded frames stay a few MB, whatever the recording's length)."""
    pending: deque = deque()
    for item in items:
        pending.append(pool.submit(fn, item))
        if len(pending) > ahead:
            yield pending.popleft().result()
    while pending:
        yield pending.popleft().result()


def reconstruct(cfg: ReconstructConfig) -> dict:
    """Fuse the split's frames into `cfg.out` (PLY) and write TWIN.json beside it; returns TWIN.json."""
    check_config(cfg)
    root, out = Path(cfg.data), Path(cfg.out)
    if not root.is_dir():
        raise SimlocError(f"--data {root}: dataset folder not found")
    check_output(out, cfg.force)
    rig = read_rig(root)
    manifest = manifest_or_none(root)
    refs = list_frames(root, cfg.split, cfg.every)
    poses = [read_pose(r.pose_path) for r in refs]  # every pose checked (rigid) before any fusion
    check_memory(cfg, observed_box(refs, poses, rig, cfg.max_depth))

    bar = show_progress(total=len(refs), unit="frame", desc=f"reconstruct {root.name}", disable=not cfg.progress)
    import_open3d()  # before the clock: loading Open3D is not fusion (seconds on a busy machine)
    t0 = time.perf_counter()
    try:
        # decoding and carrying colour into the depth camera (cv2 and numpy release the GIL) overlap
        # with fusion: 1.2x end to end on two free cores (BENCHMARKS.md)
        to_depth = ColorToDepth(rig, rig.width, rig.height)
        with ThreadPoolExecutor(2) as pool:
            frames = prefetch(pool, lambda rT: _load(*rT, rig, to_depth), zip(refs, poses))
            mesh, with_depth = fuse_frames(frames, rig, cfg.voxel_size, cfg.trunc, cfg.max_depth, bar.update,
                                           registered=True)
    finally:
        bar.close()
    fuse_s = time.perf_counter() - t0
    if with_depth == 0:
        raise SimlocError(f"{root}: every depth pixel of the {len(refs)} frames of the {cfg.split} split is invalid "
                          f"(0 or 65535) or beyond --max-depth {cfg.max_depth} m; nothing to fuse")
    fused_triangles = len(mesh.triangles)
    if fused_triangles == 0:
        raise SimlocError(f"{root}: fusing {with_depth} frames gave no surface (check the poses, --voxel-size and "
                          f"--trunc; open3d-cpu 0.19.0 is the version known to work)")
    mesh = decimate(mesh, cfg.max_triangles)
    V = np.asarray(mesh.vertices, np.float64)
    F = np.asarray(mesh.triangles, np.int64)
    C = np.asarray(mesh.vertex_colors, np.float64)
    atomic_write_bytes(out, mesh_to_ply_bytes(V, F, C))
    o3d = import_open3d()

    info = {
        "format": TWIN_FORMAT,
        "simloc_version": simloc.__version__,
        "mesh": out.name,
        "source": {"data": str(root.resolve()), "split": cfg.split, "scene": (manifest or {}).get("scene"),
                   "sequences": sorted({r.sequence for r in refs})},
        "world_frame": world_frame_from_manifest(manifest, root),
        "frames_used": len(refs),
        "frames_with_depth": with_depth,
        "every": cfg.every,
        "voxel_size": cfg.voxel_size,
        "trunc": cfg.trunc,
        "max_depth": cfg.max_depth,
        "max_triangles": cfg.max_triangles,
        "fused_triangles": fused_triangles,
        "triangles": int(len(F)),
        "vertices": int(len(V)),
        "bounds": [V.min(0).round(6).tolist(), V.max(0).round(6).tolist()],
        "colour": "colour image (registered rig)" if rig.registered
        else "colour camera through T_color_depth and colour intrinsics",
        "camera": rig.to_json(),
        "open3d_version": o3d.__version__,
        "fuse_seconds": round(fuse_s, 3),
        "fuse_fps": round(len(refs) / fuse_s, 2) if fuse_s > 0 else None,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    atomic_write_json(twin_json_path(out), info)
    return info
