"""PointNet++ set abstraction (Qi et al. 2017) in plain, batched PyTorch: farthest point
sampling, ball query, grouping, shared MLP and max pooling; then the simplified PointNet of
FusionLoc (shared MLP + global max pool, no T-Net). No compiled extension; runs on CPU and
CUDA. Reference (loop) versions of FPS and ball query live in the tests.

Under autocast the distances that choose centres and ball memberships stay in float32 (fp16's
rounding of |a|^2 + |b|^2 - 2 a.b flips memberships near the radius). On a GPU the forward is
free of host syncs: the data-dependent branches that save work on the CPU are replaced there
by unconditional selects (SYNC_FREE).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

# Largest pairwise distance matrix (elements) that FPS and ball query share; above it (large
# batches of large clouds) FPS falls back to recomputing distances to each new centre.
PAIRWISE_LIMIT = 1 << 26  # 256 MB of float32

# None: no host syncs on devices other than the CPU (where the checks that skip work are
# cheap); True / False force one path everywhere (the tests compare both).
SYNC_FREE: bool | None = None


def _sync_free(t: torch.Tensor) -> bool:
    return t.device.type != "cpu" if SYNC_FREE is None else bool(SYNC_FREE)


def sq_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, S, 3), (B, N, 3) -> (B, S, N) squared distances, |a|^2 + |b|^2 - 2 a.b clamped at 0
    (what torch.cdist computes for clouds this size, without its square root), in float32
    (float64 inputs: float64) with autocast off."""
    with torch.autocast(a.device.type, enabled=False):
        dtype = torch.promote_types(torch.promote_types(a.dtype, b.dtype), torch.float32)
        a, b = a.to(dtype), b.to(dtype)
        # a (B, S, 1) input: a full (B, S, N) one makes baddbmm several times slower on the CPU
        aa, bb = (a * a).sum(-1, keepdim=True), (b * b).sum(-1).unsqueeze(1)
        return torch.baddbmm(aa, a, b.transpose(1, 2), alpha=-2).add_(bb).clamp_min_(0)


def pairwise_sq_dist(xyz: torch.Tensor) -> torch.Tensor | None:
    """(B, N, N) squared distances between the points of each cloud, or None when that matrix
    would exceed PAIRWISE_LIMIT elements."""
    B, N, _ = xyz.shape
    if B * N * N > PAIRWISE_LIMIT:
        return None
    return sq_dist(xyz, xyz)


def farthest_point_sample(xyz: torch.Tensor, npoint: int, start: torch.Tensor | None = None,
                          d2: torch.Tensor | None = None) -> torch.Tensor:
    """xyz (B, N, 3) -> indices (B, npoint) int64 of farthest point sampling.

    start: (B,) first indices (default 0, deterministic). Each step keeps, per cloud, the
    squared distance of every point to the chosen set and takes its argmax. d2: the clouds'
    pairwise squared distances (pairwise_sq_dist); with it each step is a row lookup instead
    of a distance computation, and on the CPU the loop runs in NumPy, whose calls cost a
    fraction of torch's (benchmarks/pointnet.py: FPS 1024 -> 512 at B = 64 is 2.2x faster
    with the matrix included).
    """
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"expected xyz of shape (B, N, 3), got {tuple(xyz.shape)}")
    B, N, _ = xyz.shape
    if not 0 < npoint <= N:
        raise ValueError(f"npoint must be in [1, {N}], got {npoint}")
    cur = (torch.zeros(B, dtype=torch.long, device=xyz.device) if start is None
           else start.to(xyz.device).long())
    if d2 is not None and d2.device.type == "cpu":
        return _fps_rows_numpy(d2, npoint, cur)
    return _fps_torch(xyz, npoint, cur, d2)


def _fps_torch(xyz: torch.Tensor, npoint: int, cur: torch.Tensor, d2: torch.Tensor | None) -> torch.Tensor:
    """The FPS loop in torch (any device), from the pairwise matrix when given."""
    B, N, _ = xyz.shape
    idx = torch.empty(B, npoint, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    offset = torch.arange(B, device=xyz.device) * N
    rows = None if d2 is None else d2.reshape(B * N, N)
    for i in range(npoint):
        idx[:, i] = cur
        if rows is not None:
            torch.minimum(dist, rows.index_select(0, cur + offset), out=dist)
        else:
            dist = torch.minimum(dist, ((xyz - xyz.reshape(B * N, 3)[cur + offset].unsqueeze(1)) ** 2).sum(-1))
        cur = dist.argmax(-1)
    return idx


def _fps_rows_numpy(d2: torch.Tensor, npoint: int, start: torch.Tensor) -> torch.Tensor:
    """FPS on the CPU from the pairwise matrix with the loop in NumPy: the steps of _fps_torch,
    at about a fifth of the per-call overhead (npoint rounds of three small operations)."""
    B, N, _ = d2.shape
    rows = d2.detach().contiguous().numpy().reshape(B * N, N)
    offset = np.arange(B) * N
    dist = np.full((B, N), np.inf, dtype=rows.dtype)
    idx = np.empty((B, npoint), dtype=np.int64)
    cur = start.numpy().astype(np.int64)
    for i in range(npoint):
        idx[:, i] = cur
        np.minimum(dist, rows[cur + offset], out=dist)
        cur = dist.argmax(1)
    return torch.from_numpy(idx)


def index_points(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """points (B, N, C), idx (B, *S) -> (B, *S, C)."""
    B = points.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(points, 1, flat.unsqueeze(-1).expand(-1, -1, points.shape[-1]))
    return out.reshape(*idx.shape, points.shape[-1])


def ball_query(xyz: torch.Tensor, centers: torch.Tensor, radius: float, nsample: int,
               d2: torch.Tensor | None = None) -> torch.Tensor:
    """For each centre, the first `nsample` point indices (in index order) within `radius`,
    padded with the first one found (the centre itself when it is one of the points, as
    after FPS). xyz (B, N, 3), centers (B, S, 3) -> (B, S, nsample) int64. A centre with no
    neighbour at all gets its nearest point. d2: (B, S, N) squared centre-point distances,
    when the caller has them already.
    """
    B, N, _ = xyz.shape
    if d2 is None:
        d2 = sq_dist(centers, xyz)  # (B, S, N)
    inside = d2 <= radius * radius
    # Key: index for points inside, index + N outside; the nsample smallest keys are the
    # first nsample inside points in index order (topk is O(N log k), no full sort).
    ar = torch.arange(N, device=xyz.device)
    key = torch.where(inside, ar, ar + N)
    k = min(nsample, N)
    sel = key.topk(k, dim=-1, largest=False, sorted=True).values  # (B, S, k)
    first = sel[..., :1]
    # never after FPS, where each centre is one of the points; the check is a host sync
    if _sync_free(first) or bool((first >= N).any()):
        first = torch.where(first >= N, d2.argmin(-1, keepdim=True), first)
    sel = torch.where(sel >= N, first, sel)
    if k < nsample:
        sel = torch.cat([sel, first.expand(-1, -1, nsample - k)], dim=-1)
    return sel


class _BatchNormReLUMax(torch.autograd.Function):
    """Forward and backward of max-pool(ReLU(BatchNorm(z))) over groups of k rows, written out
    (see bn_relu_max). The backward is one pass over z for the statistics' share of the
    gradient plus a scatter of the pooled gradient onto the rows that held each maximum."""

    @staticmethod
    def forward(ctx, z, weight, bias, mean, var, batch_stats: bool, eps: float, k: int):
        M, C = z.shape
        if batch_stats:
            mean = z.sum(0) / M
            var = torch.zeros_like(mean)
            for chunk in z.split(8192):  # two-pass variance, a cache-sized temporary at a time
                var += torch.sub(chunk, mean).square_().sum(0)
            var /= M
        rstd = torch.rsqrt(var + eps)
        scale = rstd if weight is None else weight * rstd
        shift = -mean * scale if bias is None else bias - mean * scale
        groups = z.view(M // k, k, C)
        pooled, where = groups.max(1)
        negative = scale < 0
        # a falling affine map: its maximum sits at the minimum of z (the check: a host sync)
        if _sync_free(z) or bool(negative.any()):
            low, at = groups.min(1)
            pooled, where = torch.where(negative, low, pooled), torch.where(negative, at, where)
        out = torch.relu(pooled * scale + shift)
        ctx.save_for_backward(z, pooled, where, mean, rstd, scale, out)
        ctx.batch_stats, ctx.k = batch_stats, k
        ctx.has_weight, ctx.has_bias = weight is not None, bias is not None
        return out, mean, var

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out, _grad_mean, _grad_var):
        z, pooled, where, mean, rstd, scale, out = ctx.saved_tensors
        M, C = z.shape
        u = grad_out * (out > 0)
        grad_pooled = u * scale
        centred = (pooled - mean) * rstd
        grad_weight = (u * centred).sum(0) if ctx.has_weight else None
        grad_bias = u.sum(0) if ctx.has_bias else None
        if ctx.batch_stats:
            # mean and var are functions of every row: d mean / d z = 1/M, d var / d z = 2 (z - mean)/M
            d_mean = -grad_pooled.sum(0)
            d_var = -0.5 * rstd * (grad_pooled * centred).sum(0)
            a = (2.0 / M) * d_var
            grad_z = torch.addcmul((d_mean / M - a * mean).expand(M, C), z, a)
        else:
            grad_z = torch.zeros_like(z)
        grad_z.view(M // ctx.k, ctx.k, C).scatter_add_(1, where.unsqueeze(1), grad_pooled.unsqueeze(1))
        return grad_z, grad_weight, grad_bias, None, None, None, None, None


def bn_relu_max(z: torch.Tensor, bn: nn.BatchNorm1d, k: int) -> torch.Tensor:
    """max-pool(ReLU(bn(z))) over groups of k consecutive rows: z (M, C) -> (M / k, C), with the
    values, parameter gradients and running-statistics update of the three modules in a row.

    BatchNorm is, per channel, an affine map with scale gamma / sigma, and ReLU does not
    decrease, so the maximum over a group is ReLU(BN(.)) of the group's maximum of z (of its
    minimum where the scale is negative). The batch statistics still see every row, but the
    normalised (M, C) tensor, its ReLU and the max-pool's dense gradient are never formed. On
    the CPU these memory-bound passes over a set abstraction's largest tensor cost more than
    its matrix products (benchmarks/pointnet.py). Where max-pooling ties between identical
    rows (a ball query pads with repeats), the gradient goes to one of them instead of being
    split; the weights' gradients are the same.
    """
    M, C = z.shape
    if M % k:
        raise ValueError(f"bn_relu_max: {M} rows do not split into groups of {k}")
    if z.dtype in (torch.float16, torch.bfloat16):
        z = z.float()  # under autocast: statistics in float32, as BatchNorm keeps them
    batch_stats = bn.training or bn.running_mean is None
    mean = var = torch.empty(0, device=z.device)
    if not batch_stats:
        mean, var = bn.running_mean, bn.running_var
    out, mean, var = _BatchNormReLUMax.apply(z, bn.weight, bn.bias, mean, var, batch_stats, bn.eps, k)
    if bn.training and bn.track_running_stats:
        with torch.no_grad():  # as nn.BatchNorm1d updates them
            bn.num_batches_tracked.add_(1)
            f = 1.0 / float(bn.num_batches_tracked) if bn.momentum is None else bn.momentum
            bn.running_mean.mul_(1 - f).add_(mean, alpha=f)
            bn.running_var.mul_(1 - f).add_(var * (M / max(M - 1, 1)), alpha=f)
    return out


def mlp_max(layers, rows: torch.Tensor, k: int) -> torch.Tensor:
    """Run `layers` (ending in BatchNorm1d, ReLU) on rows (M, C) and max-pool groups of k rows."""
    layers = list(layers)
    if not (isinstance(layers[-2], nn.BatchNorm1d) and isinstance(layers[-1], nn.ReLU)):
        raise TypeError("mlp_max needs layers that end in BatchNorm1d, ReLU")
    for layer in layers[:-2]:
        rows = layer(rows)
    return bn_relu_max(rows, layers[-2], k)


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
            d2 = pairwise_sq_dist(xyz_d)
            cidx = farthest_point_sample(xyz_d, min(self.npoint, xyz.shape[1]), d2=d2)
            centers_d = index_points(xyz_d, cidx)
            rows = None if d2 is None else index_points(d2, cidx)  # (B, S, N)
            gidx = ball_query(xyz_d, centers_d, self.radius, self.nsample, d2=rows)
        centers = index_points(xyz, cidx)  # (B, S, 3)
        per_point = xyz if feats is None else torch.cat([xyz, feats], dim=-1)
        h = index_points(self.first(per_point), gidx)  # (B, S, K, C1)
        h = h - (centers @ self.first.weight[:, :3].T).unsqueeze(2)
        S, K, C1 = h.shape[1:]
        h = mlp_max([*self.first_post, *self.rest], h.reshape(-1, C1), K)
        return centers, h.reshape(B, S, -1)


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
    """PointNet++ SA layers followed by the simplified PointNet of the paper (its III.B.2),
    f = theta(MAX[h(x_i)]): the shared MLP h, a global max pool, then theta = FC(theta_dim) +
    ReLU (theta_dim = 0: no theta, as checkpoints written before it had). No T-Net.

    forward(points (B, N, 3) metres, camera frame) -> (B, out_dim) features.
    """

    def __init__(self, cfg: PointNetConfig, theta_dim: int = 0):
        super().__init__()
        self.cfg = cfg
        self.sa = nn.ModuleList()
        c = 0
        for npoint, radius, nsample, mlp in cfg.sa:
            self.sa.append(SetAbstraction(int(npoint), float(radius), int(nsample), c, list(mlp)))
            c = mlp[-1]
        self.global_mlp = _mlp([c + 3, *cfg.global_mlp])
        if theta_dim < 0:
            raise ValueError(f"theta_dim must be >= 0, got {theta_dim}")
        self.theta = (nn.Sequential(nn.Linear(cfg.global_mlp[-1], theta_dim), nn.ReLU(inplace=True))
                      if theta_dim else nn.Identity())
        self.out_dim = theta_dim or cfg.global_mlp[-1]

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"expected points of shape (B, N, 3), got {tuple(points.shape)}")
        xyz = points / self.cfg.point_scale
        feats = None
        for sa in self.sa:
            xyz, feats = sa(xyz, feats)
        x = xyz if feats is None else torch.cat([xyz, feats], dim=-1)
        B, S, C = x.shape
        return self.theta(mlp_max(self.global_mlp, x.reshape(B * S, C), S).reshape(B, -1))
