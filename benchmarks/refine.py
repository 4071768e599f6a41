"""Speed and accuracy of `--refine icp` (issue 14 §4) beside the network's own time per frame.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/refine.py [--data DIR] [--frames 40] [--offset 0.26]

On the test frames of a 640x480 simloc dataset (default: renders `room`, 2 x 600 frames, kinect_v1,
into a temporary folder; long sequences loop the room, so the map covers the test views), one core
(the process pinned, Open3D/OpenMP and torch at one thread): the ICP time per frame (median CPU and
wall time) against a map built once from the training frames (`fusionloc eval --refine icp` without
--map), started from the exact pose perturbed by --offset metres and 3 degrees (a regressor's
error); and, in the same run, the forward time of pointnet_pose and fusionloc (resnet34, 224 px,
1024 points) at batch 1.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before Open3D and torch load

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fusionloc.data.reader import SevenScenesReader  # noqa: E402
from fusionloc.evaluation.refine import IcpConfig, PointMap, refine_pose  # noqa: E402


def perturb(T, rng, t_m, r_deg):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = np.radians(r_deg)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    D = np.eye(4)
    D[:3, :3] = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
    d = rng.normal(size=3)
    D[:3, 3] = t_m * d / np.linalg.norm(d)
    return T @ D


def network_ms(name: str, repeats: int) -> tuple[float, float]:
    import torch

    from fusionloc.models import ModelConfig, build_model

    torch.set_num_threads(1)
    m = build_model(name, ModelConfig(pretrained="none")).eval()
    x = {"image": torch.randn(1, 3, 224, 224), "depth_image": torch.randn(1, 3, 224, 224),
         "points": torch.rand(1, 1024, 3) * torch.tensor([3.0, 2.0, 4.0])}
    x = {k: v for k, v in x.items() if k in m.inputs}
    wall, cpu = [], []
    with torch.no_grad():
        m(x)
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            m(x)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None, help="a 640x480 dataset (default: render room)")
    ap.add_argument("--map", default=None, help="map mesh or point cloud (e.g. a twin from simloc reconstruct); "
                                                "default: built from the training frames")
    ap.add_argument("--frames", type=int, default=40, help="test frames refined")
    ap.add_argument("--skip-networks", action="store_true", help="time the ICP only")
    ap.add_argument("--offset", type=float, default=0.26, help="start this far (m) from the exact pose")
    ap.add_argument("--repeats", type=int, default=10, help="network forward passes timed")
    a = ap.parse_args()
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if cpus:
        os.sched_setaffinity(0, {min(cpus)})
    tmp = None
    data = a.data
    if data is None:
        tmp = tempfile.TemporaryDirectory(prefix="refine-bench-")
        data = str(Path(tmp.name) / "room")
        subprocess.run([sys.executable, "-m", "simloc", "render", "--scene", "room", "--frames", "1200",
                        "--sequences", "2", "--test-sequences", "1", "--sensor", "kinect_v1", "--out", data,
                        "--workers", "2", "--no-progress"], check=True,
                       env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    cfg = IcpConfig()
    train = SevenScenesReader(data, "train", load_color=False)
    test = SevenScenesReader(data, "test", load_color=False, max_frames=a.frames)
    t0 = time.perf_counter()
    pmap = PointMap.from_file(a.map, cfg) if a.map else PointMap.from_frames(train, cfg)
    t_map = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    wall, cpu, t_err, conv = [], [], [], []
    for i in range(len(test)):
        fr = test.read(i)
        T0 = perturb(fr.T_world_cam, rng, a.offset, 3.0)
        w0, c0 = time.perf_counter(), time.process_time()
        r = refine_pose(pmap, fr.depth, test.rig.depth, T0)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
        t_err.append(np.linalg.norm(r.T_world_cam[:3, 3] - fr.T_world_cam[:3, 3]))
        conv.append(r.converged)
    t_err, conv = np.array(t_err), np.array(conv)
    h, w = fr.depth.shape
    print(f"map: {len(pmap)} points in {t_map:.1f} s ({pmap.source})")
    print(f"ICP, {len(test)} {w}x{h} test frames from {a.offset:g} m / 3 deg off: "
          f"{1e3 * np.median(cpu):.1f} ms CPU, {1e3 * np.median(wall):.1f} ms wall per frame (median); "
          f"converged {conv.mean():.0%}; within 5 cm {np.mean(t_err <= 0.05):.0%}; "
          f"median error of the converged {1e3 * np.median(t_err[conv]) if conv.any() else float('nan'):.1f} mm")
    for name in () if a.skip_networks else ("pointnet_pose", "fusionloc"):
        mw, mc = network_ms(name, a.repeats)
        print(f"network {name} forward, batch 1, one thread: {mc:.1f} ms CPU, {mw:.1f} ms wall per frame")
    print(f"(1-min load average {os.getloadavg()[0]:.1f}; OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')})")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
