"""Render speed: a plain pyrender use against simloc's path, same scene, same frames.

plain:  one pyrender node per scene part (the room's ~130 pieces), the same texture atlas,
        two dynamic point lights, default (lit) shading.
simloc: one merged primitive, lighting baked into vertex colours, RenderFlags.FLAT.
Both render the same poses in this process (render only, no PNG). Then the end-to-end
command `simloc render --scene room --frames N` (PNG writing and workers included) is timed.
Each figure is the median of --repeats runs.

--stages N: where a frame's time goes. One process renders N frames of `room` through the same
worker code as `simloc render --workers 1` (render_dataset), with timers around each stage:
raster (pyrender's draw, closed by glFinish so the rasteriser's work is counted here), read-back
(glReadPixels and the conversion to metres, RGB and flags), the sensor's depth and colour models,
depth to millimetres, PNG encode, file write. Wall clock and CPU time (process_time, which counts
llvmpipe's thread too) per frame. With --baseline DIR (a checkout of other code, e.g. `git worktree
add /tmp/base <commit>`), the stage and end-to-end measurements alternate between DIR's simloc and
this tree's, run after run, so that both meet the same machine load; the ratio is taken per pair.
Workers write their own files: no frame crosses a process boundary (no inter-process transfer).

    python benchmarks/render.py [--frames 30] [--repeats 3] [--e2e-frames 2000]
    python benchmarks/render.py --stages 200 --sensor kinect_v1 --e2e-frames 2000 --baseline /tmp/base --skip-raster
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

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import numpy as np  # noqa: E402

from simloc.render.trajectory import plan_sequence  # noqa: E402
from simloc.scene.build import build_scene  # noqa: E402
from simloc.scene.library import resolve_scene  # noqa: E402


def plain_scene(geometry, lights):
    import pyrender

    tex = pyrender.Texture(source=geometry.atlas, source_channels="RGB")
    scene = pyrender.Scene(ambient_light=[0.3, 0.3, 0.3])
    for part in np.unique(geometry.face_part):
        faces = geometry.indices[geometry.face_part == part]
        v = np.unique(faces)
        remap = np.full(len(geometry.positions), -1, np.int64)
        remap[v] = np.arange(len(v))
        prim = pyrender.Primitive(positions=geometry.positions[v], indices=remap[faces].astype(np.uint32),
                                  texcoord_0=geometry.uv[v],
                                  material=pyrender.MetallicRoughnessMaterial(baseColorTexture=tex))
        scene.add(pyrender.Mesh([prim]))
    for L in lights:
        pose = np.eye(4)
        pose[:3, 3] = L.position
        scene.add(pyrender.PointLight(intensity=L.intensity * 20), pose=pose)
    cam = scene.add(pyrender.IntrinsicsCamera(585, 585, 320, 240, znear=0.05, zfar=50))
    return scene, cam


def time_plain(geometry, lights, poses, K):
    import pyrender

    from simloc.geometry import opencv_to_opengl

    scene, cam = plain_scene(geometry, lights)
    r = pyrender.OffscreenRenderer(640, 480)
    r.render(scene)
    t = time.perf_counter()
    for T in poses:
        scene.set_pose(cam, opencv_to_opengl(T))
        r.render(scene)
    dt = time.perf_counter() - t
    r.delete()
    return len(poses) / dt


def time_simloc(geometry, poses, K):
    from simloc.render.renderer import Renderer

    r = Renderer(geometry, 640, 480)
    r.render(poses[0], K)
    t = time.perf_counter()
    for T in poses:
        r.render(T, K)
    dt = time.perf_counter() - t
    r.close()
    return len(poses) / dt


def _env(tree: str | None) -> dict:
    env = dict(os.environ)
    if tree:
        env["PYTHONPATH"] = os.path.abspath(tree)
    return env


def time_end_to_end(frames: int, sensor: str, tree: str | None = None) -> float:
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "simloc", "render", "--scene", "room", "--frames", str(frames),
                        "--out", os.path.join(d, "room"), "--sensor", sensor, "--no-progress"], check=True,
                       stdout=subprocess.DEVNULL, env=_env(tree))
        return time.perf_counter() - t


STAGE_ORDER = ("raster", "read-back", "sensor depth", "sensor colour", "depth to mm", "PNG encode", "file write",
               "rest")


def _timed(owner, name: str, stage: str, totals: dict, finish=None) -> None:
    """Replace owner.name by a wrapper that adds its wall and CPU seconds to totals[stage]."""
    f = getattr(owner, name)

    def wrapper(*a, **k):
        t, c = time.perf_counter(), time.process_time()
        out = f(*a, **k)
        if finish is not None:
            finish()
        acc = totals.setdefault(stage, [0.0, 0.0])
        acc[0] += time.perf_counter() - t
        acc[1] += time.process_time() - c
        return out

    setattr(owner, name, wrapper)


def stages_child(frames: int, sensor: str) -> None:
    """In this process (whatever simloc PYTHONPATH gives): render `frames` frames through
    render_dataset with one worker and print {stage: [wall ms, CPU ms] per frame} as JSON."""
    import pyrender.renderer as pyrender_renderer
    from OpenGL import GL

    import simloc.dataset.writer as writer
    import simloc.format.png as png
    from simloc.render import job, renderer

    totals: dict = {}
    _timed(pyrender_renderer.Renderer, "render", "raster", totals, finish=GL.glFinish)
    _timed(renderer.Renderer, "render", "render", totals)
    _timed(writer, "encode_depth_mm", "depth to mm", totals)
    _timed(png, "encode", "PNG encode", totals)
    _timed(writer, "atomic_write_bytes", "file write", totals)
    init = job._worker_init

    def timed_init(*a):
        init(*a)
        cls = type(job._W["sensor"])
        _timed(cls, "depth", "sensor depth", totals)
        _timed(cls, "color", "sensor colour", totals)

    job._worker_init = timed_init
    _timed(job, "_render_chunk", "frame", totals)
    with tempfile.TemporaryDirectory() as d:
        job.render_dataset(job.RenderConfig(scene="room", frames=frames, sequences=2, test_sequences=1,
                                            out=os.path.join(d, "room"), sensor=sensor, workers=1,
                                            progress=False))
    ms = {k: [v[0] / frames * 1e3, v[1] / frames * 1e3] for k, v in totals.items()}
    ms["read-back"] = [a - b for a, b in zip(ms.pop("render"), ms["raster"])]
    ms["rest"] = [a - sum(ms[s][i] for s in STAGE_ORDER[:-1]) for i, a in enumerate(ms["frame"])]
    print(json.dumps(ms))


def time_stages(frames: int, sensor: str, tree: str | None = None) -> dict:
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--stages-child", str(frames), "--sensor", sensor],
                         check=True, capture_output=True, text=True, env=_env(tree))
    return json.loads(out.stdout.strip().splitlines()[-1])


def print_stages(runs: dict[str, list[dict]], frames: int, sensor: str) -> None:
    """runs: label -> list of stage dicts; prints medians, the ratio per stage when two labels."""
    labels = list(runs)
    med = {lab: {s: [statistics.median(r[s][i] for r in runs[lab]) for i in (0, 1)] for s in (*STAGE_ORDER, "frame")}
           for lab in labels}
    print(f"\nwhere a frame's time goes: {frames} frames of room at 640x480, sensor {sensor}, one process "
          f"(render_dataset --workers 1), ms per frame, median of {len(runs[labels[0]])} runs")
    head = " | ".join(f"{lab} wall | {lab} CPU" for lab in labels)
    print(f"| stage | {head} |" + (" CPU ratio |" if len(labels) == 2 else ""))
    print("|---" * (1 + 2 * len(labels) + (len(labels) == 2)) + "|")
    for s in (*STAGE_ORDER, "frame"):
        cells = " | ".join(f"{med[lab][s][0]:.2f} | {med[lab][s][1]:.2f}" for lab in labels)
        ratio = ""
        if len(labels) == 2:
            a, b = med[labels[0]][s][1], med[labels[1]][s][1]
            ratio = f" {a / b:.2f}x |" if b > 0.05 else " - |"
        print(f"| {s} | {cells} |{ratio}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=30, help="frames per render-only measurement")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--e2e-frames", type=int, default=2000, help="0 to skip the end-to-end command")
    ap.add_argument("--sensor", default="ideal", help="sensor of the end-to-end run and of --stages")
    ap.add_argument("--stages", type=int, default=0, metavar="N", help="profile N frames stage by stage")
    ap.add_argument("--baseline", metavar="DIR", help="a checkout of other code: alternate its runs with this tree's")
    ap.add_argument("--skip-raster", action="store_true", help="skip the plain-pyrender comparison")
    ap.add_argument("--stages-child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.stages_child:
        stages_child(args.stages_child, args.sensor)
        return
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    trees = {"before": args.baseline, "after": here} if args.baseline else {"this tree": here}
    print(f"machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, no GPU (OSMesa llvmpipe); "
          f"load average at start {os.getloadavg()[0]:.1f}")
    if args.stages:
        runs = {lab: [] for lab in trees}
        for r in range(args.repeats):
            for lab, tree in (list(trees.items()) if r % 2 == 0 else list(trees.items())[::-1]):
                runs[lab].append(time_stages(args.stages, args.sensor, tree))
        print_stages(runs, args.stages, args.sensor)
    if args.skip_raster:
        if args.e2e_frames:
            end_to_end(trees, args)
        return
    spec = resolve_scene("room")
    built = build_scene(spec)
    poses = plan_sequence(built, 0, 6, args.frames, seed=0)
    K = np.array([[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]])
    n_parts = len(np.unique(built.geometry.face_part))
    plain = [time_plain(built.geometry, spec.lights, poses, K) for _ in range(args.repeats)]
    fast = [time_simloc(built.geometry, poses, K) for _ in range(args.repeats)]
    p, f = statistics.median(plain), statistics.median(fast)
    print(f"machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, no GPU (OSMesa llvmpipe)")
    print(f"room: {n_parts} parts, {len(built.geometry.indices)} triangles, 640x480, {args.frames} frames, "
          f"median of {args.repeats}")
    print(f"plain pyrender (node per part, lit): {p:7.1f} frames/s")
    print(f"simloc (merged, baked, FLAT):        {f:7.1f} frames/s")
    print(f"ratio simloc / plain:                {f / p:7.2f}x")
    if args.e2e_frames:
        end_to_end(trees, args)


def end_to_end(trees: dict, args) -> None:
    runs = {lab: [] for lab in trees}
    for r in range(args.repeats):  # order A B, then B A: a load that drifts favours neither
        for lab, tree in (list(trees.items()) if r % 2 == 0 else list(trees.items())[::-1]):
            runs[lab].append(time_end_to_end(args.e2e_frames, args.sensor, tree))
    for lab, r in runs.items():
        s = statistics.median(r)
        print(f"{lab}: simloc render --scene room --frames {args.e2e_frames} --sensor {args.sensor}: {s:.1f} s "
              f"({args.e2e_frames / s:.1f} frames/s end to end, PNG writing and start-up included; "
              f"runs: {', '.join(f'{x:.1f}' for x in r)} s)")
    if len(runs) == 2:
        a, b = runs.values()
        ratios = [x / y for x, y in zip(a, b)]
        print(f"speed-up after/before, per pair of runs: {', '.join(f'{x:.2f}' for x in ratios)}; "
              f"median {statistics.median(ratios):.2f}x")
    print(f"load average at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
