"""The faster training step changes no result: the fused Adam update against torch's default
one, same seed, same data, same losses and weights to float32 rounding; and a resumed run
from a checkpoint written by the default implementation continues with the fused one."""

from __future__ import annotations

import pytest
import torch

from fusionloc.data.dataset import DataConfig
from fusionloc.data.pointcloud import SamplingConfig
from fusionloc.data.testing import write_box_dataset
from fusionloc.data.transforms import ImageConfig
from fusionloc.models import ModelConfig
from fusionloc.models.pointnet2 import PointNetConfig
from fusionloc.training import train as train_mod
from fusionloc.training.train import TrainConfig, Trainer, make_adam

pytestmark = pytest.mark.usefixtures("quiet")  # tests/fusionloc/conftest.py


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("speed") / "box", frames=12, seed=4)


def _config(scene, out, **kw) -> TrainConfig:
    cfg = TrainConfig(data=str(scene), model="fusionloc", out=str(out), epochs=2, batch_size=4, workers=0,
                      progress=False, lr=1e-3, weight_decay=5e-4, val_every=100,
                      model_config=ModelConfig(backbone="resnet18", pretrained="none", feat_dim=32,
                                               fusion_dim=32, point=PointNetConfig.small(), theta_dim=32),
                      data_config=DataConfig(image=ImageConfig.for_size(32),
                                             sampling=SamplingConfig(num_points=64), cache=True))
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def _train(scene, out, fused: bool, monkeypatch, epochs=2, **kw):
    monkeypatch.setattr(train_mod, "FUSED_ADAM", fused)
    tr = Trainer(_config(scene, out, epochs=epochs, **kw), torch.device("cpu")).build()
    losses = [tr.train_epoch(e)["train_loss"] for e in range(tr.start_epoch, epochs)]
    return tr, losses


def test_fused_adam_gives_the_default_adams_losses_and_weights(scene, tmp_path, monkeypatch):
    """One training step per epoch (4 frames, batch 4): the first loss is the same bits (the same
    forward), the weights after the step and the next step's loss agree to float32 rounding.
    (Adam's update is about lr * sign(gradient) where a gradient is tiny, so from the second step
    on, rounding flips a few such updates; over many steps any rounding change, fused Adam or
    another thread count alike, grows into another trajectory of this chaotic optimisation. So
    the comparison is per step.)"""
    ref, ref_losses = _train(scene, tmp_path / "default", False, monkeypatch, epochs=1, max_train_frames=4)
    new, new_losses = _train(scene, tmp_path / "fused", True, monkeypatch, epochs=1, max_train_frames=4)
    assert all(g.get("fused") for g in new.opt.param_groups)
    assert not any(g.get("fused") for g in ref.opt.param_groups)
    assert ref_losses == new_losses  # the same forward pass
    ref_w, new_w = ref.model.state_dict(), new.model.state_dict()
    for k, w in ref_w.items():
        torch.testing.assert_close(new_w[k], w, rtol=1e-6, atol=1e-7, msg=k)
    init = Trainer(_config(scene, tmp_path / "init"), torch.device("cpu")).build().model.state_dict()
    moved = sum(not torch.equal(init[k], w) for k, w in ref_w.items() if w.is_floating_point())
    assert moved > 10  # the comparison covers weights that training changed
    torch.testing.assert_close(new.crit.beta, ref.crit.beta)
    second = []
    for tr in (ref, new):
        torch.manual_seed(1)  # the same dropout masks in both (torch's global generator)
        second.append(tr.train_epoch(1)["train_loss"])
    assert second[0] != ref_losses[0]
    torch.testing.assert_close(second[1], second[0], rtol=1e-5, atol=0)


def test_fused_and_default_adam_step_agree_on_random_gradients():
    g = torch.Generator().manual_seed(0)
    shapes = [(64, 3, 7, 7), (512,), (1024, 512), (6,)]
    w0 = [torch.randn(s, generator=g) for s in shapes]
    grads = [[torch.randn(s, generator=g) for s in shapes] for _ in range(4)]
    out = {}
    for fused in (False, True):
        params = [torch.nn.Parameter(w.clone()) for w in w0]
        opt = (make_adam(params, 1e-3, 5e-4) if fused
               else torch.optim.Adam(params, lr=1e-3, weight_decay=5e-4, foreach=False))
        for step in grads:
            for p, gr in zip(params, step):
                p.grad = gr.clone()
            opt.step()
        out[fused] = [p.detach() for p in params]
    for a, b, w in zip(out[False], out[True], w0):
        torch.testing.assert_close(b, a, rtol=0, atol=1e-6)
        assert (a - w).abs().max() > 1e-3  # four steps of lr 1e-3 moved the weights


def test_resume_from_a_default_adam_checkpoint_uses_the_fused_update(scene, tmp_path, monkeypatch):
    out = tmp_path / "run"
    tr, _ = _train(scene, out, False, monkeypatch, epochs=1)
    tr.save(0, {"epoch": 1, "train_loss": 1.0, "train_samples_per_s": 1.0, "train_steps": 1, "lr": 1e-3,
                "beta": 0.0, "gamma": -3.0, "epoch_time_s": 1.0}, {}, False)
    monkeypatch.setattr(train_mod, "FUSED_ADAM", True)
    resumed = Trainer(_config(scene, out, epochs=2, resume=True), torch.device("cpu")).build()
    assert resumed.start_epoch == 1 and all(g["fused"] for g in resumed.opt.param_groups)
    for k, v in tr.opt.state_dict()["state"][0].items():  # Adam's moments came back
        torch.testing.assert_close(resumed.opt.state_dict()["state"][0][k], v)
    resumed.train_epoch(1)  # and the fused kernel accepts them
