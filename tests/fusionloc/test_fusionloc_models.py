"""Models by name: output shapes, gradients to every parameter, dropout off in eval, the
MapNet loss, fitting one batch, pretrained weight loading and its errors."""

from __future__ import annotations

import warnings

import pytest
import torch
import torchvision

from fusionloc.models import MODELS, ModelConfig, PretrainedWeightsError, build_model
from fusionloc.models.attention import SelfAttention
from fusionloc.models.backbones import ResNetTrunk
from fusionloc.models.losses import MapNetLoss
from fusionloc.models.pointnet2 import PointNetConfig
from simloc.format.registry import UnknownNameError

NAMES = ["fusionloc", "pointnet_pose", "depth_posenet", "posenet", "rgbd_posenet"]


def small_cfg(**kw) -> ModelConfig:
    base = dict(backbone="resnet18", pretrained="none", feat_dim=64, fusion_dim=64,
                point=PointNetConfig(sa=[[32, 0.3, 8, [16, 32]], [8, 0.6, 8, [32, 64]]],
                                     global_mlp=[64, 128]))
    base.update(kw)
    return ModelConfig(**base)


def batch(B, S, N=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"image": torch.randn(B, 3, S, S, generator=g),
            "depth_image": torch.randn(B, 3, S, S, generator=g),
            "points": torch.rand(B, N, 3, generator=g) * torch.tensor([3.0, 2.0, 4.0])}


pytestmark = pytest.mark.usefixtures("quiet")  # tests/fusionloc/conftest.py


def test_registry_names_and_unknown():
    assert set(NAMES) == set(MODELS.names())
    with pytest.raises(UnknownNameError, match="unknown model 'atloc'; known: depth_posenet"):
        build_model("atloc", small_cfg())
    with pytest.raises(UnknownNameError, match="unknown backbone 'vgg16'"):
        build_model("posenet", small_cfg(backbone="vgg16"))


@pytest.mark.parametrize("name", NAMES)
def test_shapes_gradients_and_eval_dropout(name):
    torch.manual_seed(0)
    m = build_model(name, small_cfg())
    m.eval()
    with torch.no_grad():
        for B, S in [(1, 64), (4, 64), (1, 96), (4, 96)]:
            assert m(batch(B, S)).shape == (B, 6)
        b = batch(2, 64)
        torch.testing.assert_close(m(b), m(b))  # eval: dropout off, deterministic
    m.train()
    out = m(batch(4, 64))
    assert out.shape == (4, 6)
    (out ** 2).sum().backward()
    dead = [n for n, p in m.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert not dead, f"no gradient reaches {dead}"


def test_missing_input_is_a_clear_error():
    m = build_model("fusionloc", small_cfg()).eval()
    with pytest.raises(ValueError, match=r"FusionLoc needs batch\['points'\]"):
        m({"image": torch.randn(1, 3, 64, 64)})


def test_paper_default_config():
    cfg = ModelConfig()
    assert (cfg.backbone, cfg.feat_dim, cfg.pretrained, cfg.theta_dim) == ("resnet34", 1024, "auto", 1024)
    assert cfg.point.sa[0] == [512, 0.2, 32, [64, 64, 128]]
    assert cfg.point.global_mlp == [256, 512, 1024]
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    m = build_model("fusionloc", ModelConfig(pretrained="none"))
    assert type(m.rgb.trunk.net).__name__ == "ResNet" and m.rgb.trunk.out_dim == 512
    assert isinstance(m.rgb.attn, SelfAttention) and m.pts.out_dim == 1024
    assert isinstance(m.pts.theta[0], torch.nn.Linear) and m.pts.theta[0].in_features == 1024


def test_attention_block():
    a = SelfAttention(64)
    x = torch.randn(3, 64)
    assert a(x).shape == (3, 64)
    torch.nn.init.zeros_(a.W.weight)
    torch.nn.init.zeros_(a.W.bias)
    torch.testing.assert_close(a(x), x)  # residual


def test_mapnet_loss():
    loss = MapNetLoss()
    assert loss.beta.item() == 0.0 and loss.gamma.item() == -3.0
    p = torch.zeros(2, 6)
    t = torch.tensor([[1.0, 0, 0, 0.1, 0, 0], [0, -1.0, 0, 0, 0, 0.1]])
    expected = 1.0 * 1 + 0 + 0.1 * torch.exp(torch.tensor(3.0)) - 3
    torch.testing.assert_close(loss(p, t), expected)
    loss(p, t).backward()
    assert loss.beta.grad is not None and loss.gamma.grad is not None
    fixed = MapNetLoss(1.0, -2.0, learn=False)
    assert not fixed.beta.requires_grad
    with pytest.raises(ValueError, match=r"expected pred and target of shape \(B, 6\)"):
        loss(torch.zeros(2, 7), torch.zeros(2, 7))


@pytest.mark.parametrize("name", ["fusionloc", "pointnet_pose", "depth_posenet"])
def test_loss_falls_on_one_batch(name):
    torch.manual_seed(0)
    m = build_model(name, small_cfg(dropout=0.0))
    crit = MapNetLoss()
    opt = torch.optim.Adam(list(m.parameters()) + list(crit.parameters()), lr=1e-3)
    b = batch(4, 64)
    target = torch.randn(4, 6) * 0.5

    def errors():  # L1 errors of the translation and the rotation (log q) outputs
        with torch.no_grad():
            d = (m(b) - target).abs()
        return d[:, :3].sum(1).mean().item(), d[:, 3:].sum(1).mean().item()

    t0, r0 = errors()
    losses = []
    for _ in range(25):
        opt.zero_grad()
        loss = crit(m(b), target)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses
    t1, r1 = errors()  # both terms are fitted, not just the one the loss weighs most
    assert t1 < 0.75 * t0 and r1 < 0.5 * r0, (t0, t1, r0, r1)


def test_pretrained_from_state_dict_file(tmp_path):
    ref = torchvision.models.resnet18(weights=None)
    torch.save(ref.state_dict(), tmp_path / "r18.pth")
    trunk = ResNetTrunk("resnet18", str(tmp_path / "r18.pth"))
    torch.testing.assert_close(trunk.net.conv1.weight, ref.conv1.weight)
    torch.save({"state_dict": ref.state_dict()}, tmp_path / "wrapped.pth")
    trunk = ResNetTrunk("resnet18", str(tmp_path / "wrapped.pth"))
    torch.testing.assert_close(trunk.net.layer4[1].conv2.weight, ref.layer4[1].conv2.weight)
    with pytest.raises(PretrainedWeightsError, match="do not fit resnet34"):
        ResNetTrunk("resnet34", str(tmp_path / "r18.pth"))
    with pytest.raises(PretrainedWeightsError, match="nope.pth: pretrained weights file not found"):
        ResNetTrunk("resnet18", str(tmp_path / "nope.pth"))
    (tmp_path / "bad.pth").write_bytes(b"garbage")
    with pytest.raises(PretrainedWeightsError, match="bad.pth: cannot load weights"):
        ResNetTrunk("resnet18", str(tmp_path / "bad.pth"))


def test_imagenet_unavailable_is_clear(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))

    def offline(self, *a, **k):
        raise OSError("network unreachable")

    monkeypatch.setattr(torchvision.models.WeightsEnum, "get_state_dict", offline)
    with pytest.raises(PretrainedWeightsError, match="--pretrained none"):
        ResNetTrunk("resnet34", "imagenet")
    # a cached file is used without any download
    (tmp_path / "checkpoints").mkdir()
    ref = torchvision.models.resnet18(weights=None)
    torch.save(ref.state_dict(), tmp_path / "checkpoints" / "resnet18-f37072fd.pth")
    trunk = ResNetTrunk("resnet18", "imagenet")
    torch.testing.assert_close(trunk.net.conv1.weight, ref.conv1.weight)


def test_random_init_warns():
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        ResNetTrunk("resnet18", "none")
    assert any("random initialisation" in str(x.message) for x in w)
