"""Time farthest point sampling and one PointNet++ set abstraction forward pass at
B = 64, N = 1024 on the CPU: the vectorised fusionloc versions against plain ones
(per-cloud Python loops for FPS and ball query, grouping before the first layer); then the
point encoder's training step (forward + backward) at B = 16 with fusionloc's FPS on a
shared distance matrix and fused BatchNorm-ReLU-max-pool, against the same code with FPS
recomputing distances and the three modules run one after the other.

    .venv/bin/python benchmarks/pointnet.py [--batch 64] [--points 1024] [--repeat 3]
"""
# ruff: noqa: E402

from __future__ import annotations

import os

# passive OpenMP waiting, set before torch loads (see fusionloc/__init__.py)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import time

import numpy as np
import torch

from fusionloc.models import pointnet2
from fusionloc.models.pointnet2 import (
    PointEncoder,
    PointNetConfig,
    SetAbstraction,
    ball_query,
    farthest_point_sample,
    index_points,
    pairwise_sq_dist,
)


def fps_plain(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """One cloud at a time, one point at a time (the obvious loop)."""
    out = []
    for cloud in xyz:
        dist = torch.full((cloud.shape[0],), float("inf"))
        cur, idx = 0, []
        for _ in range(npoint):
            idx.append(cur)
            dist = torch.minimum(dist, ((cloud - cloud[cur]) ** 2).sum(-1))
            cur = int(dist.argmax())
        out.append(torch.tensor(idx))
    return torch.stack(out)


def ball_query_plain(xyz, centers, radius, nsample):
    B, S = centers.shape[:2]
    out = torch.empty(B, S, nsample, dtype=torch.long)
    for b in range(B):
        d2 = torch.cdist(centers[b], xyz[b]).square()
        for s in range(S):
            inside = torch.nonzero(d2[s] <= radius * radius).flatten()
            if len(inside) == 0:
                inside = d2[s].argmin().view(1)
            sel = inside[:nsample]
            out[b, s] = torch.cat([sel, sel[:1].expand(nsample - len(sel))])
    return out


def sa_plain(sa: SetAbstraction, xyz: torch.Tensor) -> torch.Tensor:
    """Set abstraction with the plain FPS / ball query and grouping first."""
    cidx = fps_plain(xyz, sa.npoint)
    centers = index_points(xyz, cidx)
    gidx = ball_query_plain(xyz, centers, sa.radius, sa.nsample)
    grouped = index_points(xyz, gidx) - centers.unsqueeze(2)
    h = sa.first_post(grouped.reshape(-1, 3) @ sa.first.weight.T)
    return sa.rest(h).reshape(*gidx.shape, -1).amax(2)


def mlp_max_plain(layers, rows, k):
    """The modules one after the other, then max over each group of k rows."""
    for layer in layers:
        rows = layer(rows)
    return rows.reshape(-1, k, rows.shape[1]).amax(1)


def encoder_steps(cfg: PointNetConfig, B: int, N: int, repeat: int) -> dict[str, float]:
    """Median seconds of a PointEncoder training step (forward + backward), fused and plain,
    measured alternately so that both see the same machine load."""
    torch.manual_seed(0)
    pts = torch.rand(B, N, 3) * torch.tensor([3.0, 2.0, 4.0])
    enc = PointEncoder(cfg).train()
    fused = (pointnet2.mlp_max, pointnet2.pairwise_sq_dist)
    plain = (mlp_max_plain, lambda xyz: None)

    def step(impl):
        pointnet2.mlp_max, pointnet2.pairwise_sq_dist = impl
        try:
            enc.zero_grad()
            enc(pts).square().mean().backward()
        finally:
            pointnet2.mlp_max, pointnet2.pairwise_sq_dist = fused

    times = {"fused": [], "plain": []}
    step(fused), step(plain)
    for _ in range(repeat):
        for name, impl in (("fused", fused), ("plain", plain)):
            t = time.perf_counter()
            step(impl)
            times[name].append(time.perf_counter() - t)
    return {k: float(np.median(v)) for k, v in times.items()}


def timeit(fn, repeat: int) -> float:
    fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-plain", action="store_true", help="only time the fast versions")
    a = ap.parse_args()
    torch.manual_seed(0)
    xyz = torch.rand(a.batch, a.points, 3)
    sa = SetAbstraction(512, 0.2, 32, 0, [64, 64, 128]).eval()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, B={a.batch}, "
          f"N={a.points}; SA(512, r 0.2, k 32, [64, 64, 128])")
    rows = []
    with torch.no_grad():
        t_fps = timeit(lambda: farthest_point_sample(xyz, 512), a.repeat)
        t_fps_d2 = timeit(lambda: farthest_point_sample(xyz, 512, d2=pairwise_sq_dist(xyz)), a.repeat)
        c = index_points(xyz, farthest_point_sample(xyz, 512))
        t_bq = timeit(lambda: ball_query(xyz, c, 0.2, 32), a.repeat)
        t_sa = timeit(lambda: sa(xyz), a.repeat)
        rows += [("FPS 1024 -> 512", t_fps), ("ball query 512 x 32", t_bq), ("SA forward", t_sa),
                 ("FPS 1024 -> 512 on the distance matrix (included)", t_fps_d2)]
        if not a.skip_plain:
            r = max(1, a.repeat // 3)
            rows[3:3] = [("FPS plain loop", timeit(lambda: fps_plain(xyz, 512), r)),
                     ("ball query plain loop", timeit(lambda: ball_query_plain(xyz, c, 0.2, 32), r)),
                     ("SA forward plain", timeit(lambda: sa_plain(sa, xyz), r))]
    print("| operation | ms (median) |\n|---|---|")
    for name, t in rows:
        print(f"| {name} | {t * 1000:.1f} |")
    if not a.skip_plain:
        for k in range(3):
            print(f"speed-up {rows[k][0]}: {rows[k + 3][1] / rows[k][1]:.1f}x")
        print(f"speed-up FPS on the distance matrix over FPS: {t_fps / t_fps_d2:.1f}x")

    print("\n| point encoder training step, B = 16 | plain ms | fusionloc ms | speed-up |\n|---|---|---|---|")
    for title, cfg, n in [("SSG, 1024 points (paper)", PointNetConfig(), 1024),
                          ("small, 512 points (CPU-friendly)", PointNetConfig.small(), 512)]:
        t = encoder_steps(cfg, 16, n, a.repeat)
        print(f"| {title} | {t['plain'] * 1000:.0f} | {t['fused'] * 1000:.0f} | {t['plain'] / t['fused']:.2f}x |")


if __name__ == "__main__":
    main()
