"""PointNet++ in plain PyTorch: the vectorised FPS and ball query against loop references,
and the set abstraction's per-point first layer against grouping first."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fusionloc.pointnet2 import (
    PointEncoder,
    PointNetConfig,
    SetAbstraction,
    ball_query,
    farthest_point_sample,
    index_points,
)


def fps_reference(xyz: np.ndarray, npoint: int, start: int = 0) -> list[int]:
    """Obviously-correct FPS: each step, the point farthest from all chosen ones."""
    chosen = [start]
    for _ in range(npoint - 1):
        d = np.array([min(((p - xyz[c]) ** 2).sum() for c in chosen) for p in xyz])
        chosen.append(int(np.argmax(d)))
    return chosen


def ball_query_reference(xyz: np.ndarray, center: np.ndarray, r: float, k: int) -> list[int]:
    inside = [j for j in range(len(xyz)) if ((xyz[j] - center) ** 2).sum() <= r * r]
    if not inside:
        inside = [int(np.argmin(((xyz - center) ** 2).sum(1)))]
    return (inside + [inside[0]] * k)[:k]


def test_fps_matches_reference():
    g = torch.Generator().manual_seed(0)
    xyz = torch.rand(3, 200, 3, generator=g, dtype=torch.float64)
    start = torch.tensor([0, 5, 17])
    fast = farthest_point_sample(xyz, 20, start=start)
    for b in range(3):
        assert fast[b].tolist() == fps_reference(xyz[b].numpy(), 20, int(start[b]))
    assert fast.shape == (3, 20) and len(set(fast[0].tolist())) == 20
    with pytest.raises(ValueError, match=r"npoint must be in \[1, 200\]"):
        farthest_point_sample(xyz, 201)


def test_ball_query_matches_reference():
    g = torch.Generator().manual_seed(1)
    xyz = torch.rand(2, 300, 3, generator=g, dtype=torch.float64)
    centers = torch.cat([index_points(xyz, torch.randint(0, 300, (2, 30), generator=g)),
                         torch.full((2, 2, 3), 5.0, dtype=torch.float64)], dim=1)  # far away
    for r, k in [(0.1, 8), (0.3, 16), (2.0, 400)]:
        fast = ball_query(xyz, centers, r, k)
        assert fast.shape == (2, 32, k)
        for b in range(2):
            for s in range(32):
                ref = ball_query_reference(xyz[b].numpy(), centers[b, s].numpy(), r, k)
                assert fast[b, s].tolist() == ref


def test_set_abstraction_equals_grouping_first():
    torch.manual_seed(0)
    sa = SetAbstraction(16, 0.4, 8, in_channels=5, mlp=[8, 12]).eval()
    xyz, feats = torch.rand(2, 64, 3), torch.randn(2, 64, 5)
    centers, out = sa(xyz, feats)
    # reference: group [p - c, f] first, then the full MLP on each neighbour, then max
    cidx = farthest_point_sample(xyz, 16)
    gidx = ball_query(xyz, index_points(xyz, cidx), 0.4, 8)
    grouped = torch.cat([index_points(xyz, gidx) - index_points(xyz, cidx).unsqueeze(2),
                         index_points(feats, gidx)], dim=-1)
    h = sa.first_post(grouped.reshape(-1, 8) @ sa.first.weight.T)
    ref = sa.rest(h).reshape(2, 16, 8, 12).amax(2)
    torch.testing.assert_close(centers, index_points(xyz, cidx))
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("B", [1, 4])
def test_point_encoder_shapes_and_gradient(B):
    cfg = PointNetConfig.small()
    enc = PointEncoder(cfg)
    pts = torch.rand(B, 256, 3) * 3
    enc.train(B > 1)
    y = enc(pts)
    assert y.shape == (B, 512)
    if B > 1:
        y.sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())
    with pytest.raises(ValueError, match=r"expected points of shape \(B, N, 3\)"):
        enc(torch.rand(B, 256, 4))


def test_paper_config_shapes():
    enc = PointEncoder(PointNetConfig()).eval()
    with torch.no_grad():
        assert enc(torch.rand(1, 1024, 3) * 3).shape == (1, 1024)
