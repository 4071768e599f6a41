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
from fusionloc.data.transforms import ImageConfig, color_jitter
from fusionloc.errors import ConfigError


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("ds") / "box", frames=6, width=96, height=72)


def make(scene, inputs=("image", "depth_image", "points"), train=True, jitter=0.0, **kw):
    r = SevenScenesReader(scene, "train")
    image = ImageConfig(resize=55, crop=48, color_jitter=jitter)
    cfg = DataConfig(image=image, sampling=SamplingConfig(num_points=128), **kw)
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


def test_color_jitter_scales_brightness_contrast_saturation_by_factors_in_range():
    grey = np.full((8, 8, 3), 100, np.uint8)  # contrast and saturation leave a uniform grey as it is
    outs = [color_jitter(grey, 0.4, np.random.default_rng(k)) for k in range(50)]
    for k, o in enumerate(outs):
        b = np.random.default_rng(k).uniform(0.6, 1.4, 3)[0]  # the first of its three draws is brightness
        # within torchvision's uint8 rounding of each of the three steps
        assert o.dtype == np.uint8 and np.all(np.abs(o.astype(float) - 100 * b) <= 3)
    levels = [int(o[0, 0, 0]) for o in outs]
    assert 57 <= min(levels) < 75 and 125 < max(levels) <= 143  # the whole range [0.6, 1.4] is drawn
    colour = np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    rng = np.random.default_rng(3)
    assert color_jitter(colour, 0.0, rng) is colour and rng.uniform() == np.random.default_rng(3).uniform()
    a, b = (color_jitter(colour, 0.4, np.random.default_rng(9)) for _ in range(2))
    assert np.array_equal(a, b) and not np.array_equal(a, colour)  # seeded, and it changes the image
    with pytest.raises(ConfigError, match="color_jitter 1.5: expected a strength in"):
        ImageConfig(color_jitter=1.5)


def test_color_jitter_changes_only_training_colour_and_keeps_crops_and_points(scene):
    plain, jit = make(scene), make(scene, jitter=0.5)
    for i in range(len(plain)):
        a, b = plain[i], jit[i]
        assert torch.equal(a["points"], b["points"]) and torch.equal(a["depth_image"], b["depth_image"])
        assert not torch.equal(a["image"], b["image"])
    # the same crop: per channel, the jittered pixels are a monotone-ish function of the plain ones
    a, b = plain[1]["image"][0].flatten(), jit[1]["image"][0].flatten()
    assert np.corrcoef(a.numpy(), b.numpy())[0, 1] > 0.9
    test_plain, test_jit = make(scene, train=False), make(scene, train=False, jitter=0.5)
    assert torch.equal(test_plain[2]["image"], test_jit[2]["image"])  # never at test time
