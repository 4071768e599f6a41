"""Speed of the sensor models and of `simloc degrade` (issue 3, §4 and §7; issue 14 §1: 160x120 output).

    .venv/bin/python benchmarks/sensors.py [--repeats 60] [--frames 400] [--write BENCHMARKS.md]

Per-frame times are the median of `--repeats` runs on one 640x480 frame, with the process
pinned to one core and OpenCV limited to one thread; a plain OpenCV op (5x5 Gaussian blur of
the depth) and the ideal sensor are measured in the same run as baselines. The degrade figure is
end to end (read PNGs, simulate, write PNG, link files) with 2 worker processes.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simloc.sensors import FrameContext, get_sensor  # noqa: E402
from simloc.sensors.kinect_v1 import DEPTH_EFFECTS, KinectV1Params, simulate  # noqa: E402
from simloc.sensors.synthetic import K_KINECT, room_view  # noqa: E402


def median_ms(fn, repeats: int) -> tuple[float, float]:
    """Median wall-clock and median CPU time (this process) of fn(), milliseconds.

    On a shared machine the CPU time is the fairer figure: it leaves out the time the process
    waited for a core."""
    fn()  # warm caches
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def colour_frame(h=480, w=640) -> np.ndarray:
    rng = np.random.default_rng(0)
    small = rng.integers(0, 256, (h // 16, w // 16, 3), dtype=np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def per_frame(repeats: int) -> list[tuple[str, float]]:
    depth = room_view()
    rgb = colour_frame()
    T0, T1 = np.eye(4), np.eye(4)
    T1[:3, 3] = [0.01, 0.0, 0.0]
    ctx = FrameContext(K_depth=K_KINECT, T_world_cam=T1, T_world_cam_prev=T0, seed=0, sequence=1,
                       frame_index=10)
    ideal = get_sensor("ideal")
    kinect = get_sensor("kinect_v1")
    rows = [
        ("baseline: cv2.GaussianBlur 5x5 on the depth", lambda: cv2.GaussianBlur(depth, (5, 5), 0)),
        ("baseline: ideal sensor depth", lambda: ideal.depth(depth, ctx, np.random.default_rng(0))),
        ("kinect_v1 depth, all effects, noise_scale 1", lambda: kinect.depth(depth, ctx, np.random.default_rng(0))),
        ("kinect_v1 depth, noise_scale 0", lambda: simulate(depth, K_KINECT, KinectV1Params(noise_scale=0),
                                                            np.random.default_rng(0))),
        ("kinect_v1 depth, all effects off", lambda: simulate(depth, K_KINECT, KinectV1Params(off=DEPTH_EFFECTS),
                                                              np.random.default_rng(0))),
        ("kinect_v1 colour, default (moving camera)", lambda: kinect.color(rgb, ctx, np.random.default_rng(0))),
        ("kinect_v1 colour with jpeg_quality 90",
         lambda: get_sensor("kinect_v1", jpeg_quality=90).color(rgb, ctx, np.random.default_rng(0))),
    ]
    # 160x120 output (issue 14 §1): the model on its native 640x480 grid against the model run
    # on 160x120 pixels (resample=off, the behaviour before)
    from simloc.sensors.scale import sensor_scale

    K160 = K_KINECT.copy()
    K160[:2] /= 4
    sc = sensor_scale(kinect, 160, 120)
    kin_off = get_sensor("kinect_v1", resample="off")
    ideal160 = room_view(K160, 120, 160)
    ctx160n = FrameContext(K_depth=sc.native_K(K160))
    ctx160 = FrameContext(K_depth=K160)
    rows += [
        ("160x120 output: kinect_v1 depth on 160x120 pixels (resample=off, before)",
         lambda: kin_off.depth(ideal160, ctx160, np.random.default_rng(0))),
        ("160x120 output: kinect_v1 depth on its 640x480 grid (replicate, simulate, pick: degrade)",
         lambda: sc.depth_to_output(kinect.depth(sc.to_native(ideal160), ctx160n, np.random.default_rng(0)))),
        ("160x120 output: kinect_v1 colour on its 640x480 grid, area-downsampled",
         lambda: sc.color_to_output(kinect.color(rgb, ctx, np.random.default_rng(0)))),
    ]
    from simloc.format import encode_depth_mm, encode_png

    noisy_mm = encode_depth_mm(kinect.depth(depth, ctx, np.random.default_rng(0)))
    cv_params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    rows += [
        ("PNG encode, kinect_v1 depth (uint16): OpenCV libpng, zlib level 1, SUB filter",
         lambda: cv2.imencode(".png", noisy_mm, cv_params)),
        ("PNG encode, kinect_v1 depth (uint16): simloc.format.png (libdeflate level 1, SUB filter)",
         lambda: encode_png(noisy_mm, rgb=False)),
        ("PNG encode, colour (uint8 RGB): OpenCV libpng, zlib level 1, SUB filter",
         lambda: cv2.imencode(".png", rgb, cv_params)),
        ("PNG encode, colour (uint8 RGB): simloc.format.png", lambda: encode_png(rgb, rgb=True)),
    ]
    try:  # the encoder before issue 22 §1 (faster, not deterministic): measured when installed
        from isal import isal_zlib

        from simloc.format.png import sub_filtered_rows
        rows += [
            ("PNG deflate, kinect_v1 depth: ISA-L level 1 (the writer before issue 22 §1)",
             lambda: isal_zlib.compress(sub_filtered_rows(noisy_mm).tobytes(), 1)),
            ("PNG deflate, colour: ISA-L level 1 (the writer before issue 22 §1)",
             lambda: isal_zlib.compress(sub_filtered_rows(rgb).tobytes(), 1)),
        ]
    except ImportError:
        pass
    out = []
    for name, fn in rows:
        wall, cpu = median_ms(fn, repeats)
        out.append((name, wall, cpu))
        print(f"{wall:8.2f} ms/frame wall {cpu:8.2f} ms CPU  {name}", flush=True)
    return out


def make_dataset(root: Path, frames: int) -> None:
    """A dataset with the renderer's files, made from shifted room views (no GL needed)."""
    import json

    from simloc.format import (
        CameraRig,
        atomic_write_bytes,
        encode_png,
        frame_stem,
        write_camera_json,
        write_color_png,
        write_depth_png,
        write_pose,
        write_split,
    )

    write_camera_json(root / "camera.json", CameraRig())
    write_split(root / "TrainSplit.txt", [1])
    write_split(root / "TestSplit.txt", [2])
    per = frames // 2
    base, rgb = room_view(), colour_frame()
    flags = np.zeros(base.shape, np.uint8)
    flags[50:90, 400:470] = 1
    for s in (1, 2):
        d = root / f"seq-{s:02d}"
        d.mkdir()
        for i in range(per):
            stem = frame_stem(i)
            depth = np.roll(base, i % 40, axis=1) * np.float32(1.0 + 0.002 * (i % 10))
            write_color_png(d / f"{stem}.color.png", rgb)
            write_depth_png(d / f"{stem}.depth.png", depth)
            write_depth_png(d / f"{stem}.depth.ideal.png", depth)
            atomic_write_bytes(d / f"{stem}.material.png", encode_png(flags, rgb=False))
            T = np.eye(4)
            T[0, 3] = 0.01 * i
            write_pose(d / f"{stem}.pose.txt", T)
    (root / "manifest.json").write_text(json.dumps({
        "simloc_version": "0.1.0", "scene": "bench", "sensor": {"name": "ideal", "params": {}},
        "seed": 0, "width": 640, "height": 480, "sequences": [1, 2], "train_sequences": [1],
        "test_sequences": [2], "frames_per_sequence": {"1": per, "2": per}, "complete": True}))


def degrade_throughput(frames: int, workers: int) -> float:
    from simloc.dataset.degrade import degrade_dataset

    with tempfile.TemporaryDirectory(prefix="simloc-bench-") as tmp:
        src, dst = Path(tmp) / "in", Path(tmp) / "out"
        src.mkdir()
        make_dataset(src, frames)
        n = 2 * (frames // 2)
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        degrade_dataset(src, dst, "kinect_v1", {}, workers=workers, progress=False)
        dt = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_ms = 1e3 * ((r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)) / n
    fps = n / dt
    print(f"{fps:8.1f} frames/s  simloc degrade --sensor kinect_v1, {n} frames, {workers} workers "
          f"({cpu_ms:.1f} ms CPU per frame in the workers)", flush=True)
    return fps, cpu_ms


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    return f"{os.cpu_count()} cores, no GPU, {cpu}, Python {platform.python_version()}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=60)
    ap.add_argument("--frames", type=int, default=400, help="frames for the degrade benchmark (0: skip)")
    ap.add_argument("--write", metavar="MD", help="replace the '## sensors' section of this file")
    args = ap.parse_args()

    cv2.setNumThreads(1)
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if cpus:
        os.sched_setaffinity(0, {min(cpus)})
    try:
        rows = per_frame(args.repeats)
    finally:
        if cpus:
            os.sched_setaffinity(0, cpus)
    fps = degrade_throughput(args.frames, 2) if args.frames else None

    lines = ["## sensors", "",
             f"`.venv/bin/python benchmarks/sensors.py --repeats {args.repeats} --frames {args.frames}`"
             f" on {machine()}; one 640x480 frame, one core, OpenCV 1 thread, median of "
             f"{args.repeats} runs; 1-min load average {os.getloadavg()[0]:.1f} at the end (the machine "
             "is shared: the CPU-time column leaves out waiting for a core).", "",
             "| what | ms/frame (wall clock) | ms/frame (CPU time) |", "|---|---|---|"]
    lines += [f"| {name} | {wall:.2f} | {cpu:.2f} |" for name, wall, cpu in rows]
    if fps is not None:
        fps, cpu_ms = fps
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        lines += ["", f"`simloc degrade --sensor kinect_v1` end to end ({2 * (args.frames // 2)} frames, "
                      f"2 worker processes): **{fps:.0f} frames/s** wall clock (1-min load average "
                      f"{load:.1f} when it finished); the workers used {cpu_ms:.1f} ms of CPU per "
                      f"frame, i.e. {2000 / cpu_ms:.0f} frames/s when both cores are free."]
    text = "\n".join(lines) + "\n"
    print()
    print(text)
    if args.write:
        path = Path(args.write)
        old = path.read_text() if path.exists() else "# Benchmarks\n"
        start = old.find("## sensors")
        if start < 0:
            new = old.rstrip("\n") + "\n\n" + text
        else:
            nxt = old.find("\n## ", start + 1)
            new = old[:start] + text + (old[nxt + 1:] if nxt >= 0 else "")
        path.write_text(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
