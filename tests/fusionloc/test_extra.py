"""Extra training data (`--extra-train`): the share of extra frames per batch, the world-frame
check, and the pose normalisation fitted on --data alone."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
import torch

from fusionloc.data.dataset import DataConfig, PoseDataset
from fusionloc.data.extra import MixedBatchSampler, check_world_frames, mixed_train_set, open_extras, set_epoch
from fusionloc.data.poses import PoseNormalization
from fusionloc.data.reader import SevenScenesReader
from fusionloc.data.testing import write_box_dataset
from fusionloc.errors import ConfigError


def _epoch(s: MixedBatchSampler, epoch: int = 0):
    s.set_epoch(epoch)
    return list(iter(s))


@pytest.mark.parametrize("ratio,batch", [(0.25, 8), (0.3, 8), (0.5, 6), (0.1, 32)])
def test_every_batch_has_the_asked_share(ratio, batch):
    n_real, n_extra = 200, 70
    s = MixedBatchSampler(n_real, n_extra, batch, ratio, seed=1)
    batches = _epoch(s)
    assert len(batches) == len(s)
    extra = [sum(i >= n_real for i in b) for b in batches]
    full = [b for b in batches if len(b) == batch]
    for b, k in zip(batches, extra):
        if len(b) == batch:
            assert abs(k - ratio * batch) < 1.0  # each full batch within one frame of the share
    k_full = sum(sum(i >= n_real for i in b) for b in full)
    assert k_full / (len(full) * batch) == pytest.approx(ratio, abs=1.0 / (len(full) * batch) + 1e-9)
    real = Counter(i for b in batches for i in b if i < n_real)
    assert sorted(real) == list(range(n_real)) and set(real.values()) == {1}  # every real frame once
    drawn = Counter(i for b in batches for i in b if i >= n_real)
    assert max(drawn.values()) - min(drawn.values()) <= 1  # extras cycle evenly
    assert all(n_real <= i < n_real + n_extra for i in drawn)


def test_default_share_is_in_proportion_and_seeded():
    s = MixedBatchSampler(90, 30, 8, None, seed=3)
    assert s.ratio == pytest.approx(0.25)
    a, b = _epoch(s, 0), _epoch(s, 0)
    assert a == b and _epoch(s, 1) != a
    assert _epoch(MixedBatchSampler(90, 30, 8, None, seed=4), 0) != a
    assert MixedBatchSampler(90, 0, 8, None).ratio == 0.0


def test_ranks_share_the_batches():
    whole = _epoch(MixedBatchSampler(100, 40, 4, 0.25, seed=0))
    parts = [_epoch(MixedBatchSampler(100, 40, 4, 0.25, seed=0, rank=r, world=2)) for r in (0, 1)]
    assert parts[0] + parts[1] != whole and sorted(map(tuple, parts[0] + parts[1])) == sorted(map(tuple, whole))


def test_bad_ratios_are_refused():
    for r in (-0.1, 1.0, float("nan")):
        with pytest.raises(ConfigError, match="--extra-ratio"):
            MixedBatchSampler(10, 10, 4, r)
    with pytest.raises(ConfigError, match="no real frame"):
        MixedBatchSampler(10, 10, 1, 0.9)


def _with_manifest(root, world_frame):
    (root / "manifest.json").write_text(json.dumps({"scene": "x", "world_frame": world_frame}))
    return root


def test_extra_data_of_another_world_frame_is_refused(tmp_path):
    real = write_box_dataset(tmp_path / "box", 1, 1, frames=4, width=40, height=30)
    same = _with_manifest(write_box_dataset(tmp_path / "twinviews", 1, 1, frames=6, width=40, height=30, seed=1),
                          "folder:box")
    other = _with_manifest(write_box_dataset(tmp_path / "room", 1, 1, frames=6, width=40, height=30), "scene:room@1")
    bare = write_box_dataset(tmp_path / "bare", 1, 1, frames=6, width=40, height=30)
    assert check_world_frames(real, [same]) == ["folder:box"]
    with pytest.raises(ConfigError, match=r"--extra-train .*room.*'scene:room@1'.*'folder:box'"):
        check_world_frames(real, [same, other])
    with pytest.raises(ConfigError, match="no manifest"):
        check_world_frames(real, [bare])
    with pytest.raises(ConfigError, match="not found"):
        check_world_frames(real, [tmp_path / "nope"])


def test_extras_use_the_normalisation_of_the_real_data(tmp_path):
    real_root = write_box_dataset(tmp_path / "box", 1, 1, frames=8, width=40, height=30)
    extra_root = _with_manifest(write_box_dataset(tmp_path / "views", 1, 1, frames=6, width=40, height=30, seed=7),
                                "folder:box")
    reader = SevenScenesReader(real_root, "train")
    norm = PoseNormalization.fit(reader.poses[:, :3, 3])
    cfg = DataConfig()
    real = PoseDataset(reader, ("points",), cfg, norm, train=True, seed=0)
    readers, sources = open_extras(real_root, [extra_root])
    assert sources[0].frames == 6 and sources[0].world_frame == "folder:box"
    ds = mixed_train_set(real, readers, cfg, norm)
    sampler = MixedBatchSampler(len(real), 6, 4, 0.5, seed=0)
    set_epoch(ds, sampler, 2)
    assert all(d.epoch == 2 for d in ds.datasets)
    batch = next(iter(sampler))
    for i in batch:
        s = ds[i]
        # target translation = the frame's own translation normalised with --data's statistics
        np.testing.assert_allclose(s["target"][:3].numpy(), norm.normalize(s["t"].numpy().astype(np.float64)),
                                   atol=1e-5)
    extra_t = torch.stack([ds[len(real) + k]["t"] for k in range(6)]).numpy()
    np.testing.assert_allclose(extra_t, readers[0].poses[:, :3, 3], atol=1e-5)
    assert PoseNormalization.fit(np.concatenate([reader.poses, readers[0].poses])[:, :3, 3]) != norm


def test_train_with_extra_data_records_it(tmp_path):
    """`fusionloc train --extra-train`: the normalisation is --data's, the extra frames join the
    training set, config.json and the checkpoint name the extra data and the share used; another
    world frame is refused (exit 2). The share per batch is proven on the sampler above."""
    import warnings

    from fusionloc.commands.cli import main
    from fusionloc.models.checkpoint import load_checkpoint

    warnings.simplefilter("ignore")
    real = write_box_dataset(tmp_path / "box", 2, 1, frames=8, width=40, height=30, seed=1)
    views = _with_manifest(write_box_dataset(tmp_path / "views", 1, 1, frames=16, width=40, height=30, seed=2),
                           "folder:box")
    tiny = ["--model", "pointnet_pose", "--epochs", "1", "--pretrained", "none", "--point-net", "small",
            "--points", "64", "--batch-size", "4", "--workers", "0", "--no-progress", "--val-split", "test"]
    out = tmp_path / "run"
    assert main(["train", "--data", str(real), "--extra-train", str(views), "--extra-ratio", "0.5",
                 "--out", str(out), *tiny]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["extra_train"] == [str(views)] and cfg["extra_ratio_used"] == 0.5
    assert cfg["extra_data"][0]["frames"] == 16 and cfg["extra_data"][0]["world_frame"] == "folder:box"
    assert cfg["real_train_frames"] == 16 and cfg["train_frames"] == 32
    reader = SevenScenesReader(real, "train")
    np.testing.assert_allclose(cfg["normalization"]["mean"], reader.poses[:, :3, 3].mean(0), atol=1e-9)
    ck = load_checkpoint(out / "last.pt")
    assert ck["extra_data"] == cfg["extra_data"]
    # the evaluation and the report say which extra data the checkpoint was trained with
    assert main(["eval", "--data", str(real), "--checkpoint", str(out / "last.pt"), "--out", str(out / "ev"),
                 "--workers", "0", "--no-progress"]) == 0
    m = json.loads((out / "ev" / "metrics.json").read_text())
    assert m["extra_data"] == cfg["extra_data"] and m["extra_ratio_used"] == 0.5
    assert main(["report", str(out / "ev"), "--out", str(tmp_path / "rep")]) == 0
    assert f"trained with extra data (`--extra-train`): {views.resolve()} (16 frames)" in \
        (tmp_path / "rep" / "report.md").read_text()
    row = json.loads((tmp_path / "rep" / "report.json").read_text())[0]
    assert row["extra_train"] == f"{views.resolve()} (16 frames)" and row["extra_ratio_used"] == 0.5
    other = _with_manifest(write_box_dataset(tmp_path / "room", 1, 1, frames=4, width=40, height=30), "scene:room@1")
    assert main(["train", "--data", str(real), "--extra-train", str(other), "--out", str(tmp_path / "r2"),
                 *tiny]) == 2
