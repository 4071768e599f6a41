r"""How far do a real Kinect's holes repeat from one frame to a later one? A ceiling for a hole model.

    simloc render --scene twin-train.ply --trajectory REAL/seq-02 --sensor ideal --rig registered --out TWIN_AT
    python examples/hole_repeatability.py --real REAL/seq-02 --twin-at TWIN_AT/seq-01 \
        --out docs/real/hole_repeatability.md

For frame pairs (i, i + lag) of one real sequence: frame i's holes against frame i + lag's holes
warped to frame i's pose through the twin (frame i's twin depth back-projected, moved by the two
recorded poses, projected into frame i + lag, kept where the twin at i + lag sees the same surface
within 5 %), on the pixels where the twin has a surface; and the same without warping. If holes stick
to surfaces, the warped overlap stays high as the pose changes; a model that knows where each surface
loses the pattern can reach about as much, a model of per-pixel appearance alone far less.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from simloc.format import atomic_write_text, read_depth_png, read_pose  # noqa: E402
from simloc.sensors.residual import valid_region  # noqa: E402

F, CX, CY = 585.0, 320.0, 240.0  # the 7-Scenes depth camera (the twin render's registered rig at 640 x 480)


def warped_iou(real: Path, twin: Path, i: int, j: int) -> tuple[float, float]:
    stem = lambda k: f"frame-{k:06d}"  # noqa: E731
    ref = read_depth_png(twin / f"{stem(i)}.depth.ideal.png")
    h, w = ref.shape
    cov = (ref > 0) & valid_region(ref.shape)
    hi = (read_depth_png(real / f"{stem(i)}.depth.png") <= 0) & cov
    rj = read_depth_png(real / f"{stem(j)}.depth.png")
    refj = read_depth_png(twin / f"{stem(j)}.depth.ideal.png")
    T = np.linalg.inv(read_pose(real / f"{stem(j)}.pose.txt")) @ read_pose(real / f"{stem(i)}.pose.txt")
    v, u = np.mgrid[0:h, 0:w]
    P = np.stack([(u - CX) / F * ref, (v - CY) / F * ref, ref], -1).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    z = P[:, 2]
    uj = np.rint(F * P[:, 0] / np.maximum(z, 1e-6) + CX).astype(int)
    vj = np.rint(F * P[:, 1] / np.maximum(z, 1e-6) + CY).astype(int)
    idx = np.flatnonzero((z > 0.1) & (uj >= 0) & (uj < w - 8) & (vj >= 0) & (vj < h))
    seen = np.zeros(h * w, bool)
    seen[idx] = np.abs(refj[vj[idx], uj[idx]] - z[idx]) < 0.05 * z[idx]  # the same surface, not occluded
    hj = np.zeros(h * w, bool)
    hj[idx] = rj[vj[idx], uj[idx]] <= 0
    m = cov.ravel() & seen
    a, b = hi.ravel() & m, hj & m
    a2, b2 = hi, (rj <= 0) & cov
    return (a & b).sum() / max(1, (a | b).sum()), (a2 & b2).sum() / max(1, (a2 | b2).sum())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", required=True, help="a real sequence folder (frame-*.depth.png, .pose.txt)")
    ap.add_argument("--twin-at", required=True, help="the twin drawn at that sequence's poses (ideal, registered)")
    ap.add_argument("--lags", default="1,2,4,10,30", help="frame lags (default: 1,2,4,10,30)")
    ap.add_argument("--step", type=int, default=8, help="every N-th frame starts a pair (default: 8)")
    ap.add_argument("--out", help="write the table here (.md)")
    a = ap.parse_args(argv)
    real, twin = Path(a.real), Path(a.twin_at)
    n = len(list(real.glob("frame-*.pose.txt")))
    lines = ["| lag (frames, 30 Hz) | pairs | warped hole IoU | unwarped hole IoU |", "|---|---|---|---|"]
    for lag in (int(x) for x in a.lags.split(",")):
        pairs = [warped_iou(real, twin, i, i + lag) for i in range(0, n - lag, a.step)]
        wi, ui = np.mean(pairs, axis=0) if pairs else (np.nan, np.nan)
        lines.append(f"| {lag} | {len(pairs)} | {wi:.3f} | {ui:.3f} |")
        print(lines[-1], flush=True)
    if a.out:
        atomic_write_text(a.out, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
