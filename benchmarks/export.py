"""Export speed against render speed at the same size (issue 21: exporting 2000 640x480 frames
takes no longer than rendering them).

One run: `simloc render --scene room --frames N` (kinect_v1, 640x480, --workers W) is timed end to
end, then `simloc export --format F` of that dataset for each format, each timed end to end in a
fresh process (imports included, as a user runs it) and its output removed before the next. The
figure is the ratio export seconds / render seconds (below 1: the export is faster). With
--rig 7scenes the render has an unregistered rig, so every export also registers depth to colour.

    python benchmarks/export.py [--frames 2000] [--formats ace,tum,colmap,kapture] [--rig registered|7scenes]
                                [--workers 2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def timed(args: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "simloc", *args], env=env, check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--formats", default="ace,tum,colmap,kapture")
    p.add_argument("--rig", choices=["registered", "7scenes"], default="registered")
    p.add_argument("--workers", type=int, default=2, help="render processes and export threads")
    p.add_argument("--keep", default=None, help="folder for the dataset and exports (default: a temporary one)")
    a = p.parse_args()
    base = Path(a.keep or tempfile.mkdtemp(prefix="simloc-export-bench-"))
    data = base / "room"
    load_before = os.getloadavg()
    render_s = timed(["render", "--scene", "room", "--frames", str(a.frames), "--rig", a.rig, "--out", str(data),
                      "--workers", str(a.workers), "--no-progress", "--force"])
    rows = []
    for fmt in a.formats.split(","):
        out = base / f"export-{fmt}"
        shutil.rmtree(out, ignore_errors=True)
        s = timed(["export", "--data", str(data), "--format", fmt, "--out", str(out), "--workers", str(a.workers),
                   "--no-progress"])
        rows.append({"format": fmt, "seconds": round(s, 1), "frames_per_s": round(a.frames / s, 1),
                     "ratio_to_render": round(s / render_s, 2), "output_GB": round(du(out) / 1e9, 2)})
        shutil.rmtree(out, ignore_errors=True)
    if not a.keep:
        shutil.rmtree(base, ignore_errors=True)
    result = {"frames": a.frames, "size": "640x480", "rig": a.rig, "workers": a.workers,
              "render_seconds": round(render_s, 1), "render_frames_per_s": round(a.frames / render_s, 1),
              "exports": rows, "loadavg_before": [round(x, 2) for x in load_before],
              "loadavg_after": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count(),
              "python": platform.python_version()}
    print(json.dumps(result, indent=2))
    print("\n| format | export s | frames/s | export / render |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['format']} | {r['seconds']} | {r['frames_per_s']} | {r['ratio_to_render']} |")
    print(f"(render: {result['render_seconds']} s, {result['render_frames_per_s']} frames/s, "
          f"{a.frames} frames, rig {a.rig}; load {result['loadavg_before']} -> {result['loadavg_after']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
