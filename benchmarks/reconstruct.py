"""Digital-twin speed: TSDF fusion (`simloc reconstruct`) and rendering a twin, at 640x480.

1. Integration only (frames decoded beforehand): Open3D's ScalableTSDFVolume at the default
   voxel size, in a child process with idle OpenMP threads sleeping (OMP_WAIT_POLICY=PASSIVE,
   what simloc sets) against the baseline of spinning ones (ACTIVE).
2. End to end: `reconstruct()` (PNG decoding in threads, fusion, meshing, PLY writing).
3. Rendering the twin (simloc's renderer, 640x480, colour + depth) at its full size and at
   --max-triangles budgets, against the procedural `room` scene it was rendered from.
4. `--parts colour`: CPU time a frame of carrying colour into the depth camera (unregistered rigs),
   ColorToDepth against the per-frame rotation it replaced (rotate_per_frame), on one thread.
5. `--parts load`: end to end (`reconstruct()` in a fresh child process) alone and with one
   CPU-bound process (a busy loop) beside it, for libgomp's default wait (spinning 300 000 times,
   the baseline), OMP_WAIT_POLICY=PASSIVE and what simloc sets when nothing is set (a short spin,
   simloc/dataset/reconstruct.py SPIN_COUNT); the settings interleave within every repeat.
6. `--parts stride`: CPU ms a frame of integration alone (one thread, frames decoded beforehand) with
   Open3D's depth_sampling_stride 4 (what simloc uses: the baseline), 8 and 16 (the pixels that decide
   which volume units a frame touches) and volume units of 16 voxels a side (simloc's) and 8, every
   pair interleaved in every repeat; how far each mesh is from the baseline's (share of vertices more
   than 1 cm from the other mesh, both ways); and the frames/s one core gives with the frame's
   decoding (measured once) added.
Each figure is the median of --repeats runs. The dataset is a `simloc render --scene room` at
640x480 with kinect_v1 (rendered first into a temporary folder unless --data is given).

    python benchmarks/reconstruct.py [--data DIR] [--frames 150] [--repeats 3]
        [--parts integrate,e2e,render,colour,load,stride]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child_integrate(data: str, frames: int) -> float:
    """frames/s of fuse_frames over `frames` preloaded frames of the train split."""
    from simloc.dataset.reconstruct import _load, fuse_frames, list_frames
    from simloc.format import read_pose, read_rig

    rig = read_rig(data)
    refs = list_frames(Path(data), "train", 1)[:frames]
    loaded = [_load(r, read_pose(r.pose_path), rig) for r in refs]
    t0 = time.perf_counter()
    mesh, _ = fuse_frames(loaded, rig, 0.01, 0.04, 4.0)
    return len(loaded) / (time.perf_counter() - t0)


def integrate_fps(data: str, frames: int, policy: str) -> float:
    env = {**os.environ, "OMP_WAIT_POLICY": policy, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, __file__, "--child", data, "--frames", str(frames)], env=env,
                       capture_output=True, text=True, check=True)
    return float(p.stdout.strip().splitlines()[-1])


def child_e2e(data: str, frames: int) -> float:
    """frames/s of reconstruct() (decode + fuse) over the first `frames` train frames, in this process."""
    from simloc.dataset.reconstruct import ReconstructConfig, reconstruct

    with tempfile.TemporaryDirectory() as tmp:
        sub = _subset(data, frames, Path(tmp) / "data")
        info = reconstruct(ReconstructConfig(data=str(sub), out=str(Path(tmp) / "t.ply"), progress=False))
    return float(info["fuse_fps"])


def _subset(data: str, frames: int, out: Path) -> Path:
    """A folder of symbolic links to the first `frames` frames of the train split (one sequence)."""
    from simloc.dataset.reconstruct import list_frames

    refs = list_frames(Path(data), "train", 1)[:frames]
    seq = out / "seq-01"
    seq.mkdir(parents=True)
    for k, r in enumerate(refs):
        for f in r.stem.parent.glob(r.stem.name + ".*"):
            (seq / (f"frame-{k:06d}" + f.name[len(r.stem.name):])).symlink_to(f.resolve())
    (out / "TrainSplit.txt").write_text("sequence1\n")
    (out / "TestSplit.txt").write_text("")
    if (Path(data) / "camera.json").is_file():
        (out / "camera.json").symlink_to((Path(data) / "camera.json").resolve())
    return out


BASELINE = "libgomp's default (GOMP_SPINCOUNT=300000)"
LOAD_SETTINGS = {  # name -> environment changes (None: remove the variable)
    BASELINE: {"OMP_WAIT_POLICY": None, "GOMP_SPINCOUNT": "300000"},
    "OMP_WAIT_POLICY=PASSIVE": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": None},
    "simloc (nothing set)": {"OMP_WAIT_POLICY": None, "GOMP_SPINCOUNT": None},
    "OMP_NUM_THREADS=1": {"OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": None, "GOMP_SPINCOUNT": None},
    "PASSIVE, OMP_NUM_THREADS=3": {"OMP_NUM_THREADS": "3", "OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": None},
    "PASSIVE, OMP_NUM_THREADS=4": {"OMP_NUM_THREADS": "4", "OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": None},
}
LOAD_KEYS = dict(zip(("default", "passive", "simloc", "threads1", "passive3", "passive4"), LOAD_SETTINGS))


def _hog() -> subprocess.Popen:
    """One CPU-bound process: a Python busy loop."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def e2e_fps(data: str, frames: int, changes: dict, hog: bool) -> float:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for k, v in changes.items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    h = _hog() if hog else None
    try:
        p = subprocess.run([sys.executable, __file__, "--child-e2e", data, "--frames", str(frames)], env=env,
                           capture_output=True, text=True, check=True)
    finally:
        if h is not None:
            h.kill()
            h.wait()
    return float(p.stdout.strip().splitlines()[-1])


def load_part(data: str, frames: int, repeats: int, names: list[str]) -> dict:
    """Median end-to-end frames/s per (setting, alone | beside a busy loop), interleaved per repeat."""
    runs = {(s, h): [] for s in names for h in (False, True)}
    for _ in range(repeats):
        for (s, h), v in runs.items():
            v.append(e2e_fps(data, frames, LOAD_SETTINGS[s], h))
    med = {k: statistics.median(v) for k, v in runs.items()}
    base = med.get((BASELINE, False))
    print("| setting | alone | beside one busy process | beside / alone | alone vs the default alone |")
    print("|---|---|---|---|---|")
    for s in names:
        a, b = med[(s, False)], med[(s, True)]
        rel = f"{a / base:.2f}x" if base else "(default not run)"
        print(f"| {s} | {a:.1f} frames/s | {b:.1f} frames/s | {b / a:.2f}x | {rel} |")
    print(f"(median of {repeats}; {frames} frames end to end; 1-min load average now {os.getloadavg()[0]:.1f})")
    return {f"load {s} {'busy' if h else 'alone'}": v for (s, h), v in med.items()}


def rotate_per_frame(to_depth, depth, color):
    """The baseline of --parts colour: ColorToDepth as it was before 2026-12-23, rotating z K^-1 (u, v, 1)
    into the colour camera in every frame (the same image but for float rounding)."""
    import cv2
    import numpy as np

    rig = to_depth.rig
    d, c = rig.depth, rig.color
    u, v = np.meshgrid(np.arange(rig.width, dtype=np.float32) + 0.5, np.arange(rig.height, dtype=np.float32) + 0.5)
    rx, ry = (u - d.cx) / d.fx, (v - d.cy) / d.fy
    T = np.asarray(rig.T_color_depth, np.float64)
    R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
    x, y = rx * depth, ry * depth
    xc = R[0, 0] * x + R[0, 1] * y + R[0, 2] * depth + t[0]
    yc = R[1, 0] * x + R[1, 1] * y + R[1, 2] * depth + t[1]
    zc = R[2, 0] * x + R[2, 1] * y + R[2, 2] * depth + t[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        mx = (c.fx * xc / zc + c.cx - 0.5).astype(np.float32)
        my = (c.fy * yc / zc + c.cy - 0.5).astype(np.float32)
    h, w = color.shape[:2]
    inside = (depth > 0) & (zc > 1e-6) & (mx >= -0.5) & (mx <= w - 0.5) & (my >= -0.5) & (my <= h - 0.5)
    mx[~inside], my[~inside] = -10.0, -10.0
    out = cv2.remap(color, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.where(inside, depth, 0.0).astype(np.float32), out


# (volume_unit_resolution, depth_sampling_stride): the first is simloc's (the baseline)
UNIT_STRIDES = ((16, 4), (16, 8), (16, 16), (8, 4), (8, 8), (8, 16))


def _key(unit: int, stride: int) -> str:
    return f"{unit}/{stride}"


def child_stride(data: str, frames: int, repeats: int) -> dict:
    """--parts stride in this process (started with OMP_NUM_THREADS=1): CPU ms a frame of decoding
    (PNGs, colour carried into the depth camera) and, per (volume unit, stride), of integration and
    meshing, median of the repeats (settings interleaved), and each mesh's distance from the baseline's."""
    import numpy as np

    from simloc.dataset.reconstruct import ColorToDepth, _load, fuse_frames, import_open3d, list_frames
    from simloc.format import read_pose, read_rig

    o3d = import_open3d()
    rig = read_rig(data)
    to_depth = None if rig.registered else ColorToDepth(rig, rig.width, rig.height)
    refs = list_frames(Path(data), "train", 1)[:frames]
    t0 = time.process_time()
    loaded = [_load(r, read_pose(r.pose_path), rig, to_depth) for r in refs]
    out = {"decode": {"cpu_ms": 1000 * (time.process_time() - t0) / len(refs)}}
    ms, meshes = {c: [] for c in UNIT_STRIDES}, {}
    for _ in range(repeats):
        for unit, stride in UNIT_STRIDES:
            t0 = time.process_time()
            meshes[unit, stride], _ = fuse_frames(loaded, rig, 0.01, 0.04, 4.0, registered=True,
                                                  depth_sampling_stride=stride, volume_unit_resolution=unit)
            ms[unit, stride].append(1000 * (time.process_time() - t0) / len(loaded))  # meshing included
    base = o3d.geometry.PointCloud(meshes[UNIT_STRIDES[0]].vertices)
    for c in UNIT_STRIDES:
        other = o3d.geometry.PointCloud(meshes[c].vertices)
        far_new = float((np.asarray(other.compute_point_cloud_distance(base)) > 0.01).mean())
        far_base = float((np.asarray(base.compute_point_cloud_distance(other)) > 0.01).mean())
        out[_key(*c)] = {"cpu_ms": statistics.median(ms[c]), "triangles": len(meshes[c].triangles),
                         "far_from_baseline": far_new, "baseline_far_from_it": far_base}
    return out


def stride_part(data: str, frames: int, repeats: int) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, __file__, "--child-stride", data, "--frames", str(frames), "--repeats",
                        str(repeats)], env=env, capture_output=True, text=True, check=True)
    res = json.loads(p.stdout.strip().splitlines()[-1])
    decode = res.pop("decode")["cpu_ms"]
    base = res[_key(*UNIT_STRIDES[0])]["cpu_ms"]
    print("| volume unit (voxels) / depth_sampling_stride | CPU ms a frame (integrate + mesh) | vs baseline "
          "| frames/s on one core with decoding | triangles | its vertices > 1 cm from the baseline mesh "
          "| baseline's > 1 cm from it |")
    print("|---|---|---|---|---|---|---|")
    for k, r in res.items():
        print(f"| {k}{' (simloc, baseline)' if k == _key(*UNIT_STRIDES[0]) else ''} | {r['cpu_ms']:.1f} | "
              f"{base / r['cpu_ms']:.2f}x | {1000 / (decode + r['cpu_ms']):.1f} | {r['triangles']} | "
              f"{100 * r['far_from_baseline']:.2f} % | {100 * r['baseline_far_from_it']:.2f} % |")
    print(f"(median of {repeats}, {frames} frames, one thread; decoding {decode:.1f} CPU ms a frame, once)")
    return {"decode cpu_ms": decode, **{f"unit/stride {k} cpu_ms": r["cpu_ms"] for k, r in res.items()}}


def colour_part(data: str, frames: int, repeats: int) -> dict:
    """CPU ms a frame of carrying colour into the depth camera (ColorToDepth) against the baseline
    rotate_per_frame, on one thread, the two interleaved in every repeat; median of the repeats."""
    import cv2
    import numpy as np

    from simloc.dataset.reconstruct import ColorToDepth, list_frames
    from simloc.format import read_color, read_depth_png, read_rig

    cv2.setNumThreads(1)
    rig = read_rig(data)
    if rig.registered:
        print("colour: the rig is registered (no colour to carry); skipped")
        return {}
    to_depth = ColorToDepth(rig, rig.width, rig.height)
    loaded = [(read_depth_png(r.depth_path, rig.depth_scale), read_color(r.color_path))
              for r in list_frames(Path(data), "train", 1)[:frames]]
    ms = {"rotate per frame (baseline)": [], "ColorToDepth": []}
    worst = 0
    for _ in range(repeats):
        for name, fn in (("rotate per frame (baseline)", lambda dc: rotate_per_frame(to_depth, *dc)),
                         ("ColorToDepth", lambda dc: to_depth(*dc))):
            t0 = time.process_time()
            for dc in loaded:
                fn(dc)
            ms[name].append(1000 * (time.process_time() - t0) / len(loaded))
    for dc in loaded:
        (d0, c0), (d1, c1) = rotate_per_frame(to_depth, *dc), to_depth(*dc)
        assert np.array_equal(d0, d1), "ColorToDepth keeps another set of depth pixels than the baseline"
        worst = max(worst, int(np.abs(c0.astype(np.int16) - c1).max()))
    med = {k: statistics.median(v) for k, v in ms.items()}
    base = med["rotate per frame (baseline)"]
    print("| colour into the depth camera | CPU ms a frame | vs baseline |")
    print("|---|---|---|")
    for k, v in med.items():
        print(f"| {k} | {v:.2f} | {base / v:.2f}x |")
    print(f"(median of {repeats}, {len(loaded)} frames, one thread; the same depth pixels, colours within {worst} "
          f"of 255)")
    return {f"colour {k}": v for k, v in med.items()}


def render_fps(geometry, poses, K, n: int = 30) -> float:
    from simloc.render.renderer import Renderer

    r = Renderer(geometry, 640, 480)
    r.render(poses[0], K)
    t0 = time.perf_counter()
    for T in poses[:n]:
        r.render(T, K)
    dt = time.perf_counter() - t0
    r.close()
    return min(n, len(poses)) / dt


def run_child(a) -> bool:
    """The child-process modes (hidden options): run one, print its result; False when none was asked."""
    if a.child_stride:
        print(json.dumps(child_stride(a.child_stride, a.frames, a.repeats)))
    elif a.child:
        print(child_integrate(a.child, a.frames))
    elif a.child_e2e:
        print(child_e2e(a.child_e2e, a.frames))
    else:
        return False
    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--parts", default="integrate,e2e,render", help="which measurements, comma-separated")
    ap.add_argument("--load-settings", default="default,passive,simloc",
                    help="--parts load: which of default,passive,simloc,threads1,passive3,passive4 to measure")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--child-e2e", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--child-stride", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if run_child(a):
        return
    from simloc.dataset.reconstruct import ReconstructConfig, reconstruct
    from simloc.format import read_pose, read_rig
    from simloc.scene.build import build_scene
    from simloc.scene.library import resolve_scene

    tmp = tempfile.TemporaryDirectory()
    data = a.data
    if data is None:
        data = str(Path(tmp.name) / "room")
        subprocess.run([sys.executable, "-m", "simloc", "render", "--scene", "room", "--frames", str(2 * a.frames),
                        "--sequences", "2", "--test-sequences", "1", "--out", data, "--no-progress"],
                       check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; "
          f"data {data}, {a.frames} frames of 640x480")
    res = {}
    parts = set(a.parts.split(","))
    if "colour" in parts:
        res.update(colour_part(data, a.frames, a.repeats))
    if "stride" in parts:
        res.update(stride_part(data, a.frames, a.repeats))
    if "load" in parts:
        res.update(load_part(data, a.frames, a.repeats, [LOAD_KEYS[k] for k in a.load_settings.split(",")]))
    if parts <= {"load", "colour", "stride"}:
        print(json.dumps({k: round(v, 2) for k, v in res.items()}))
        return
    for policy in ("ACTIVE", "PASSIVE") if "integrate" in parts else ():
        res[f"integrate_{policy}"] = statistics.median(integrate_fps(data, a.frames, policy) for _ in range(a.repeats))
    if "integrate" in parts:
        print(f"integration only, OMP_WAIT_POLICY=ACTIVE (baseline): {res['integrate_ACTIVE']:.1f} frames/s")
        print(f"integration only, OMP_WAIT_POLICY=PASSIVE (simloc):  {res['integrate_PASSIVE']:.1f} frames/s "
              f"({res['integrate_PASSIVE'] / res['integrate_ACTIVE']:.1f}x)")

    twin = Path(tmp.name) / "twin.ply"
    e2e = []
    for _ in range(a.repeats if "e2e" in parts else 1):
        info = reconstruct(ReconstructConfig(data=data, out=str(twin), max_triangles=0, force=True,
                                             progress=False))
        e2e.append(info["fuse_fps"])
    n_used, full = info["frames_used"], info["fused_triangles"]
    res["end_to_end"] = statistics.median(e2e)
    once = "" if "e2e" in parts else "(one run) "
    print(f"{once}end to end (decode + fuse), {n_used} frames: {res['end_to_end']:.1f} frames/s; "
          f"{info['fused_triangles']} triangles")

    if "render" not in parts:
        print(json.dumps({k: round(v, 2) for k, v in res.items()}))
        return
    rig = read_rig(data)
    K = rig.depth.matrix()
    poses = [read_pose(p) for p in sorted((Path(data) / "seq-02").glob("*.pose.txt"))][::5]
    variants = {"room scene (baseline)": build_scene(resolve_scene("room")).geometry}
    for budget in [0, 600_000, 400_000, 200_000, 100_000]:
        if budget and budget >= full:
            continue
        path = Path(tmp.name) / f"twin_{budget}.ply"
        i = reconstruct(ReconstructConfig(data=data, out=str(path), max_triangles=budget, force=True,
                                          progress=False))
        variants[f"twin, {i['triangles']} triangles (--max-triangles {budget})"] = \
            build_scene(resolve_scene(str(path))).geometry
    # rounds interleave the variants, so that the machine's drift hits them alike
    fps = {k: [] for k in variants}
    for _ in range(a.repeats):
        for k, g in variants.items():
            fps[k].append(render_fps(g, poses, K))
    base = statistics.median(fps["room scene (baseline)"])
    for k, v in fps.items():
        res["render " + k] = statistics.median(v)
        print(f"render {k}: {statistics.median(v):.1f} frames/s ({statistics.median(v) / base:.2f}x the room scene)")
    print(json.dumps({k: round(v, 2) for k, v in res.items()}))


if __name__ == "__main__":
    main()
