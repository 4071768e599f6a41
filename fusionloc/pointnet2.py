"""PointNet++ set abstraction (Qi et al. 2017) in plain, batched PyTorch: farthest point
sampling, ball query, grouping, shared MLP and max pooling; then the simplified PointNet of
FusionLoc (shared MLP + global max pool, no T-Net). No compiled extension; runs on CPU and
CUDA. Reference (loop) versions of FPS and ball query live in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn


def farthest_point_sample(xyz: torch.Tensor, npoint: int, start: torch.Tensor | None = None
                          ) -> torch.Tensor:
    """xyz (B, N, 3) -> indices (B, npoint) int64 of farthest point sampling.

    start: (B,) first indices (default 0, deterministic). Each step keeps, per cloud, the
    squared distance of every point to the chosen set and takes its argmax.
    """
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"expected xyz of shape (B, N, 3), got {tuple(xyz.shape)}")
    B, N, _ = xyz.shape
    if not 0 < npoint <= N:
        raise ValueError(f"npoint must be in [1, {N}], got {npoint}")
    idx = torch.empty(B, npoint, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    cur = (torch.zeros(B, dtype=torch.long, device=xyz.device) if start is None
           else start.to(xyz.device).long())
    ar = torch.arange(B, device=xyz.device)
    for i in range(npoint):
        idx[:, i] = cur
        c = xyz[ar, cur].unsqueeze(1)  # (B, 1, 3)
        dist = torch.minimum(dist, ((xyz - c) ** 2).sum(-1))
        cur = dist.argmax(-1)
    return idx


def index_points(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """points (B, N, C), idx (B, *S) -> (B, *S, C)."""
    B = points.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(points, 1, flat.unsqueeze(-1).expand(-1, -1, points.shape[-1]))
    return out.reshape(*idx.shape, points.shape[-1])


def ball_query(xyz: torch.Tensor, centers: torch.Tensor, radius: float, nsample: int
               ) -> torch.Tensor:
    """For each centre, the first `nsample` point indices (in index order) within `radius`,
    padded with the first one found (the centre itself when it is one of the points, as
    after FPS). xyz (B, N, 3), centers (B, S, 3) -> (B, S, nsample) int64. A centre with no
    neighbour at all gets its nearest point.
    """
    B, N, _ = xyz.shape
    d2 = torch.cdist(centers, xyz).square_()  # (B, S, N)
    inside = d2 <= radius * radius
    # Key: index for points inside, index + N outside; the nsample smallest keys are the
    # first nsample inside points in index order (topk is O(N log k), no full sort).
    ar = torch.arange(N, device=xyz.device)
    key = torch.where(inside, ar, ar + N)
    k = min(nsample, N)
    sel = key.topk(k, dim=-1, largest=False, sorted=True).values  # (B, S, k)
    first = sel[..., :1]
    first = torch.where(first >= N, d2.argmin(-1, keepdim=True), first)
    sel = torch.where(sel >= N, first, sel)
    if k < nsample:
        sel = torch.cat([sel, first.expand(-1, -1, nsample - k)], dim=-1)
    return sel


def _mlp(channels: list[int]) -> nn.Sequential:
    """Shared MLP on channels-last rows (M, C): Linear (no bias) + BatchNorm + ReLU."""
    layers: list[nn.Module] = []
    for cin, cout in zip(channels[:-1], channels[1:]):
        layers += [nn.Linear(cin, cout, bias=False), nn.BatchNorm1d(cout), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """One SSG set abstraction: FPS to `npoint` centres, ball query (radius, nsample),
    group relative coordinates (+ features), shared MLP, max over each group.

    forward(xyz (B, N, 3), feats (B, N, C) or None) -> (centres (B, npoint, 3),
    feats (B, npoint, mlp[-1])).

    The first linear layer is applied per point before grouping and the centre's share is
    subtracted after: W [p - c, f] = W [p, f] - W [c, 0] (no bias), the same numbers for
    fewer multiplications. Channels-last Linear layers run faster than 1x1 convolutions on
    the CPU.
    """

    def __init__(self, npoint: int, radius: float, nsample: int, in_channels: int, mlp: list[int]):
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        self.first = nn.Linear(in_channels + 3, mlp[0], bias=False)
        self.first_post = nn.Sequential(nn.BatchNorm1d(mlp[0]), nn.ReLU(inplace=True))
        self.rest = _mlp(list(mlp))

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None = None):
        B = xyz.shape[0]
        with torch.no_grad():
            xyz_d = xyz.detach().float()
            cidx = farthest_point_sample(xyz_d, min(self.npoint, xyz.shape[1]))
            centers_d = index_points(xyz_d, cidx)
            gidx = ball_query(xyz_d, centers_d, self.radius, self.nsample)
        centers = index_points(xyz, cidx)  # (B, S, 3)
        per_point = xyz if feats is None else torch.cat([xyz, feats], dim=-1)
        h = index_points(self.first(per_point), gidx)  # (B, S, K, C1)
        h = h - (centers @ self.first.weight[:, :3].T).unsqueeze(2)
        S, K, C1 = h.shape[1:]
        h = self.rest(self.first_post(h.reshape(-1, C1)))
        return centers, h.reshape(B, S, K, -1).amax(dim=2)


@dataclass
class PointNetConfig:
    """Point stream: SA layers as (npoint, radius, nsample, mlp), then a shared MLP with a
    global max pool. Points are divided by `point_scale` (metres) first, so the radii are in
    units of point_scale (defaults: the standard SSG for 1024 points, radii 0.2 and 0.4 at
    a 2 m scale, i.e. 0.4 m and 0.8 m)."""

    sa: list = field(default_factory=lambda: [
        [512, 0.2, 32, [64, 64, 128]],
        [128, 0.4, 64, [128, 128, 256]],
    ])
    global_mlp: list = field(default_factory=lambda: [256, 512, 1024])
    point_scale: float = 2.0

    @classmethod
    def small(cls) -> PointNetConfig:
        """A CPU-friendly configuration for 256-512 points."""
        return cls(sa=[[128, 0.2, 16, [32, 32, 64]], [32, 0.4, 16, [64, 64, 128]]],
                   global_mlp=[128, 256, 512])


class PointEncoder(nn.Module):
    """PointNet++ SA layers followed by the simplified PointNet (no T-Net).

    forward(points (B, N, 3) metres, camera frame) -> (B, out_dim) features.
    """

    def __init__(self, cfg: PointNetConfig):
        super().__init__()
        self.cfg = cfg
        self.sa = nn.ModuleList()
        c = 0
        for npoint, radius, nsample, mlp in cfg.sa:
            self.sa.append(SetAbstraction(int(npoint), float(radius), int(nsample), c, list(mlp)))
            c = mlp[-1]
        self.global_mlp = _mlp([c + 3, *cfg.global_mlp])
        self.out_dim = cfg.global_mlp[-1]

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"expected points of shape (B, N, 3), got {tuple(points.shape)}")
        xyz = points / self.cfg.point_scale
        feats = None
        for sa in self.sa:
            xyz, feats = sa(xyz, feats)
        x = xyz if feats is None else torch.cat([xyz, feats], dim=-1)
        B, S, C = x.shape
        return self.global_mlp(x.reshape(B * S, C)).reshape(B, S, -1).amax(dim=1)
