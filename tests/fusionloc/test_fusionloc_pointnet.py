"""PointNet++ in plain PyTorch: the vectorised FPS and ball query against loop references,
and the set abstraction's per-point first layer against grouping first."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from fusionloc.models import pointnet2
from fusionloc.models.pointnet2 import (
    PointEncoder,
    PointNetConfig,
    SetAbstraction,
    ball_query,
    bn_relu_max,
    farthest_point_sample,
    index_points,
    pairwise_sq_dist,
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


def test_fps_on_the_distance_matrix_picks_the_same_points(monkeypatch):
    g = torch.Generator().manual_seed(4)
    xyz = torch.rand(4, 300, 3, generator=g, dtype=torch.float64)
    start = torch.tensor([0, 7, 299, 150])
    d2 = pairwise_sq_dist(xyz)
    assert d2.shape == (4, 300, 300)
    torch.testing.assert_close(d2[2, 5, 9], ((xyz[2, 5] - xyz[2, 9]) ** 2).sum())
    by_rows = farthest_point_sample(xyz, 64, start=start, d2=d2)  # NumPy loop on the CPU
    assert torch.equal(by_rows, farthest_point_sample(xyz, 64, start=start))
    assert torch.equal(by_rows, pointnet2._fps_torch(xyz, 64, start, d2))  # the loop CUDA runs
    for b in range(2):
        assert by_rows[b, :10].tolist() == fps_reference(xyz[b].numpy(), 10, int(start[b]))
    monkeypatch.setattr(pointnet2, "PAIRWISE_LIMIT", 4 * 300 * 300 - 1)
    assert pairwise_sq_dist(xyz) is None  # too large: FPS falls back to per-step distances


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


def _shuffled_keep_first(pts: torch.Tensor, seed: int) -> torch.Tensor:
    """The same clouds with points 1..N-1 in another order (point 0, where FPS starts, stays)."""
    g = torch.Generator().manual_seed(seed)
    perm = torch.cat([torch.zeros(1, dtype=torch.long), 1 + torch.randperm(pts.shape[1] - 1, generator=g)])
    return pts[:, perm]


def _max_ball_count(xyz: torch.Tensor, radius: float) -> int:
    return int(((torch.cdist(xyz, xyz) <= radius).sum(-1)).max())


@pytest.mark.parametrize("B", [1, 4])
def test_point_encoder_is_a_set_function_and_every_weight_learns(B):
    """A point cloud is a set: the features do not depend on the order of its points, nor on
    the other clouds of the batch; every weight gets a gradient; the cloud's position matters."""
    torch.manual_seed(0)
    cfg = PointNetConfig.small()
    enc = PointEncoder(cfg)
    pts = torch.rand(B, 256, 3, dtype=torch.float64) * 4  # 4 m: several points per ball
    enc = enc.double()
    # no ball overflows nsample, so the grouping keeps the same points in any order
    assert _max_ball_count(pts / cfg.point_scale, cfg.sa[0][1]) <= cfg.sa[0][2]
    enc.train(B > 1)
    y = enc(pts)
    assert y.shape == (B, 512)
    if B > 1:
        y.sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())
    enc.eval()
    with torch.no_grad():
        y = enc(pts)
        torch.testing.assert_close(enc(_shuffled_keep_first(pts, 1)), y, rtol=1e-9, atol=1e-9)
        for b in range(B):  # each cloud's features are its own, whatever else is in the batch
            torch.testing.assert_close(enc(pts[b : b + 1]), y[b : b + 1], rtol=1e-9, atol=1e-9)
        # but not a function of the shape alone: the cloud 1 m further away (the camera
        # 1 m back) gives other features, which is what a pose regressor needs
        shifted = enc(pts + torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        assert ((shifted - y).abs().amax(dim=1) > 1e-4).all()
    with pytest.raises(ValueError, match=r"expected points of shape \(B, N, 3\)"):
        enc(torch.rand(B, 256, 4))


def test_paper_config_is_order_invariant_with_1024_global_features():
    torch.manual_seed(1)
    cfg = PointNetConfig()
    enc = PointEncoder(cfg).double().eval()
    pts = torch.rand(2, 1024, 3, dtype=torch.float64) * 4
    with torch.no_grad():
        y = enc(pts)
        assert y.shape == (2, 1024)
        # order invariance, where no ball of either SA layer holds more than its nsample
        assert _max_ball_count(pts / cfg.point_scale, cfg.sa[0][1]) <= cfg.sa[0][2]
        torch.testing.assert_close(enc(_shuffled_keep_first(pts, 2)), y, rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(enc(pts[1:]), y[1:], rtol=1e-9, atol=1e-9)
        # the global features are a max over the centres: ReLU outputs, never all zero
        assert (y >= 0).all() and (y > 0).any(dim=1).all()


@pytest.mark.parametrize("training", [True, False])
def test_fused_bn_relu_max_equals_the_three_modules(training):
    G, k, C = 6, 5, 4
    g = torch.Generator().manual_seed(2)
    z = torch.randn(G * k, C, generator=g, dtype=torch.float64) * 2 + 1
    z[5:10] = z[5]  # one group of identical rows, as ball-query padding makes
    bns = [nn.BatchNorm1d(C).double() for _ in range(2)]
    for bn in bns:
        with torch.no_grad():  # one falling channel (negative gamma), one below zero after BN
            bn.weight.copy_(torch.tensor([1.5, -0.7, 0.3, 2.0]))
            bn.bias.copy_(torch.tensor([0.1, 0.2, -0.3, -5.0]))
            bn.running_mean.fill_(0.5)
            bn.running_var.fill_(2.0)
        bn.train(training)
    z_ref, z_fused = z.clone().requires_grad_(), z.clone().requires_grad_()
    ref = torch.relu(bns[0](z_ref)).view(G, k, C).amax(1)
    out = bn_relu_max(z_fused, bns[1], k)
    torch.testing.assert_close(out, ref)
    grad = torch.randn(G, C, generator=g, dtype=torch.float64)
    ref.backward(grad)
    out.backward(grad)
    for name in ("weight", "bias"):
        torch.testing.assert_close(getattr(bns[1], name).grad, getattr(bns[0], name).grad)
    for name in ("running_mean", "running_var", "num_batches_tracked"):
        torch.testing.assert_close(getattr(bns[1], name), getattr(bns[0], name))
    # rows' gradients agree, except that a tie between identical rows goes to one of them
    keep = torch.ones(G * k, dtype=torch.bool)
    keep[5:10] = False
    torch.testing.assert_close(z_fused.grad[keep], z_ref.grad[keep])
    torch.testing.assert_close(z_fused.grad[5:10].sum(0), z_ref.grad[5:10].sum(0))
    with pytest.raises(ValueError, match="do not split into groups of 7"):
        bn_relu_max(z, bns[1], 7)


def test_encoder_training_step_equals_the_plain_modules(monkeypatch):
    """A whole PointEncoder step with the fused pooling and FPS on the distance matrix: the
    same output, parameter gradients and running statistics as modules run one by one."""

    def mlp_max_plain(layers, rows, k):
        for layer in layers:
            rows = layer(rows)
        return rows.reshape(-1, k, rows.shape[1]).amax(1)

    torch.manual_seed(0)
    cfg = PointNetConfig(sa=[[32, 0.3, 8, [16, 24]], [8, 0.6, 8, [24, 32]]], global_mlp=[32, 48])
    fused = PointEncoder(cfg).double().train()
    plain = PointEncoder(cfg).double().train()
    plain.load_state_dict(fused.state_dict())
    pts = torch.rand(3, 128, 3, dtype=torch.float64) * 3
    y_fused = fused(pts)
    monkeypatch.setattr(pointnet2, "mlp_max", mlp_max_plain)
    monkeypatch.setattr(pointnet2, "pairwise_sq_dist", lambda xyz: None)
    y_plain = plain(pts)
    torch.testing.assert_close(y_fused, y_plain)
    w = torch.randn_like(y_plain)
    (y_fused * w).sum().backward()
    (y_plain * w).sum().backward()
    for (name, p_f), p_p in zip(fused.named_parameters(), plain.parameters()):
        torch.testing.assert_close(p_f.grad, p_p.grad, msg=name)
    for (name, b_f), b_p in zip(fused.named_buffers(), plain.buffers()):
        torch.testing.assert_close(b_f, b_p, msg=name)


def test_fused_pooling_under_autocast_keeps_float32_statistics():
    torch.manual_seed(0)
    bn = nn.BatchNorm1d(8).train()
    z = (torch.randn(64, 8) * 3).requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = bn_relu_max(z.bfloat16(), bn, 4)
    out.sum().backward()
    assert out.dtype == torch.float32 and z.grad.dtype == torch.float32
    assert bn.running_mean.dtype == torch.float32
    ref = torch.relu(nn.functional.batch_norm(z.detach().bfloat16().float(), None, None, training=True))
    torch.testing.assert_close(out.detach(), ref.view(16, 4, 8).amax(1))


def test_distances_stay_float32_under_autocast():
    """Under autocast the squared distances (and so ball memberships and FPS) are computed
    in float32 with autocast off; in fp16 they flip memberships near the radius."""
    g = torch.Generator().manual_seed(0)
    xyz = torch.rand(4, 512, 3, generator=g) * 2 - 1
    centers = xyz[:, :128]
    exact = pointnet2.sq_dist(centers, xyz)
    for dtype in (torch.float16, torch.bfloat16):
        with torch.autocast("cpu", dtype=dtype):
            d2 = pointnet2.sq_dist(centers, xyz)
            groups = ball_query(xyz, centers, 0.2, 32)
        assert d2.dtype == torch.float32
        torch.testing.assert_close(d2, exact)
        torch.testing.assert_close(groups, ball_query(xyz, centers, 0.2, 32), rtol=0, atol=0)
    # the fault it prevents: the same formula in fp16 flips some memberships
    a, b = centers.half(), xyz.half()
    aa, bb = (a * a).sum(-1, keepdim=True), (b * b).sum(-1).unsqueeze(1)
    low = (aa - 2 * a @ b.transpose(1, 2) + bb).float().clamp_min(0)
    flips = ((low <= 0.04) != (exact <= 0.04)).float().mean().item()
    assert flips > 0


def test_sync_free_path_equals_the_checked_one(monkeypatch):
    """The GPU default (no host syncs: unconditional selects) gives the checked path's values
    and gradients, with a negative BatchNorm scale and a centre with no neighbour."""
    torch.manual_seed(0)
    cfg = PointNetConfig.small()
    enc = PointEncoder(cfg, theta_dim=16).double().train()
    with torch.no_grad():
        enc.sa[0].rest[1].weight[:5] *= -1  # falling affine maps in a fused BN
    pts = torch.randn(3, 256, 3, dtype=torch.double)
    out = {}
    for sync_free in (False, True):
        monkeypatch.setattr(pointnet2, "SYNC_FREE", sync_free)
        enc.zero_grad()
        y = enc(pts)
        y.square().sum().backward()
        out[sync_free] = (y.detach(), [p.grad.clone() for p in enc.parameters()])
    torch.testing.assert_close(out[True][0], out[False][0])
    for a, b in zip(out[True][1], out[False][1]):
        torch.testing.assert_close(a, b)
    xyz = torch.rand(1, 64, 3, dtype=torch.double)
    far = torch.full((1, 2, 3), 10.0, dtype=torch.double)  # no point within the radius
    monkeypatch.setattr(pointnet2, "SYNC_FREE", True)
    free = ball_query(xyz, far, 0.1, 4)
    monkeypatch.setattr(pointnet2, "SYNC_FREE", False)
    torch.testing.assert_close(free, ball_query(xyz, far, 0.1, 4), rtol=0, atol=0)


def test_theta_after_the_max_pool():
    """f = theta(MAX[h(x)]): theta (FC + ReLU) maps the pooled vector to theta_dim; 0 keeps
    the pooled vector (what configs written before theta mean)."""
    from fusionloc.models import ModelConfig, build_model
    from fusionloc.models.checkpoint import model_from_checkpoint

    cfg = PointNetConfig.small()
    enc = PointEncoder(cfg, theta_dim=48).eval()
    y = enc(torch.randn(2, 128, 3))
    assert y.shape == (2, 48) and bool((y >= 0).all()) and enc.out_dim == 48
    assert isinstance(enc.theta[0], nn.Linear) and enc.theta[0].in_features == cfg.global_mlp[-1]
    assert PointEncoder(cfg, theta_dim=0).out_dim == cfg.global_mlp[-1]
    m = build_model("pointnet_pose", ModelConfig(point=cfg, theta_dim=48, pretrained="none"))
    assert m.head.fc_t.in_features == 48 and m.pts.theta[0].out_features == 48
    old = ModelConfig(point=cfg, theta_dim=0, pretrained="none")
    old_model = build_model("pointnet_pose", old)
    d = old.to_dict()
    del d["theta_dim"]  # a checkpoint written before theta existed
    assert ModelConfig.from_dict(d).theta_dim == 0
    ck = {"model": "pointnet_pose", "model_config": d, "state_dict": old_model.state_dict()}
    assert isinstance(model_from_checkpoint(ck).pts.theta, nn.Identity)
