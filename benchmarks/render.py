"""Render speed: a plain pyrender use against simloc's path, same scene, same frames.

plain:  one pyrender node per scene part (the room's ~130 pieces), the same texture atlas,
        two dynamic point lights, default (lit) shading.
simloc: one merged primitive, lighting baked into vertex colours, RenderFlags.FLAT.
Both render the same poses in this process (render only, no PNG). Then the end-to-end
command `simloc render --scene room --frames N` (PNG writing and workers included) is timed.
Each figure is the median of --repeats runs.

    python benchmarks/render.py [--frames 30] [--repeats 3] [--e2e-frames 2000]
"""

from __future__ import annotations

import argparse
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


def time_end_to_end(frames: int, sensor: str) -> float:
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "simloc", "render", "--scene", "room", "--frames", str(frames),
                        "--out", os.path.join(d, "room"), "--sensor", sensor, "--no-progress"], check=True,
                       stdout=subprocess.DEVNULL)
        return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=30, help="frames per render-only measurement")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--e2e-frames", type=int, default=2000, help="0 to skip the end-to-end command")
    ap.add_argument("--sensor", default="ideal", help="sensor of the end-to-end run")
    args = ap.parse_args()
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
        runs = [time_end_to_end(args.e2e_frames, args.sensor) for _ in range(args.repeats)]
        s = statistics.median(runs)
        print(f"simloc render --scene room --frames {args.e2e_frames} --sensor {args.sensor}: {s:.1f} s "
              f"({args.e2e_frames / s:.1f} frames/s end to end, PNG writing and start-up included; "
              f"runs: {', '.join(f'{x:.1f}' for x in runs)} s)")


if __name__ == "__main__":
    main()
