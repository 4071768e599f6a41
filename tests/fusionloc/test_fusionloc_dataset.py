"""fusionloc.data.dataset: samples for each model's inputs, seeded randomness, the cache."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from fusionloc.data.dataset import DataConfig, PoseDataset, worker_init
from fusionloc.data.pointcloud import SamplingConfig
from fusionloc.data.poses import PoseNormalization, qexp
from fusionloc.data.reader import SevenScenesReader
from fusionloc.data.testing import write_box_dataset
from fusionloc.data.transforms import ImageConfig


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("ds") / "box", frames=6, width=96, height=72)


def make(scene, inputs=("image", "depth_image", "points"), train=True, **kw):
    r = SevenScenesReader(scene, "train")
    cfg = DataConfig(image=ImageConfig.for_size(48), sampling=SamplingConfig(num_points=128), **kw)
    norm = PoseNormalization.fit(r.poses[:, :3, 3])
    return PoseDataset(r, inputs, cfg, norm, train=train, seed=7)


def test_sample_contents(scene):
    ds = make(scene)
    s = ds[3]
    assert s["image"].shape == (3, 48, 48) and s["depth_image"].shape == (3, 48, 48)
    assert s["points"].shape == (128, 3) and s["points"][:, 2].min() > 0
    assert s["target"].shape == (6,) and not s["few_points"]
    t_back = ds.norm.denormalize(s["target"][:3].double().numpy())
    np.testing.assert_allclose(t_back, ds.reader.poses[3][:3, 3], atol=1e-5)
    q = qexp(s["target"][3:].double().numpy())
    assert abs(abs(q @ s["q"].double().numpy()) - 1) < 1e-5


def test_randomness_is_seeded_by_epoch_and_index(scene):
    ds = make(scene)
    a, b = ds[2], ds[2]
    assert torch.equal(a["points"], b["points"]) and torch.equal(a["image"], b["image"])
    ds.set_epoch(1)
    assert not torch.equal(ds[2]["points"], a["points"])
    test = make(scene, train=False)
    test.set_epoch(5)
    c = test[2]
    test.set_epoch(6)
    assert torch.equal(test[2]["image"], c["image"])  # centre crop at test time


def test_cache_and_workers_give_the_same_samples(scene):
    plain = make(scene, inputs=("image",))
    cached = make(scene, inputs=("image",), cache=True)
    assert torch.equal(plain[1]["image"], cached[1]["image"])
    assert 1 in cached._cache
    loader = DataLoader(plain, batch_size=4, num_workers=2, worker_init_fn=worker_init)
    b = next(iter(loader))
    assert torch.equal(b["image"][1], plain[1]["image"])
    assert b["target"].shape == (4, 6) and b["index"].tolist() == [0, 1, 2, 3]


def test_only_requested_inputs_are_decoded(scene):
    ds = make(scene, inputs=("points",))
    s = ds[0]
    assert "image" not in s and "depth_image" not in s
    assert not ds.reader.load_color
    with pytest.raises(ValueError, match="unknown inputs"):
        make(scene, inputs=("lidar",))


def test_data_config_round_trip():
    cfg = DataConfig(image=ImageConfig.for_size(64), register_depth=True)
    assert DataConfig.from_dict(cfg.to_dict()) == cfg
