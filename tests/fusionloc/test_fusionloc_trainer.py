"""The trainer's parts on tiny box scenes: fresh augmentation per epoch under --cache with
persistent workers, the validation split that selects best.pt, metrics.csv and its plot, run
folders (refuse, --resume, --force), GradScaler state, parse-time range checks, and
--pretrained auto."""

from __future__ import annotations

import csv
import json
import warnings

import numpy as np
import pytest
import torch
import torchvision
from torch.utils.data import DataLoader

from fusionloc.commands.cli import main, numeric
from fusionloc.data.dataset import DataConfig, worker_init
from fusionloc.data.pointcloud import SamplingConfig
from fusionloc.data.testing import write_box_dataset
from fusionloc.data.transforms import ImageConfig
from fusionloc.evaluation import plots
from fusionloc.models import ModelConfig, backbones
from fusionloc.models.backbones import PretrainedWeightsError, ResNetTrunk
from fusionloc.models.checkpoint import load_checkpoint, save_checkpoint
from fusionloc.models.pointnet2 import PointNetConfig
from fusionloc.training.runlog import COLUMNS, MetricsLog
from fusionloc.training.train import TrainConfig, Trainer
from tests.fusionloc import conftest

TINY = [*conftest.TINY, "--theta-dim", "32"]  # the shared tiny model with a 32-wide theta


pytestmark = pytest.mark.usefixtures("quiet")  # tests/fusionloc/conftest.py


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("trn") / "box", frames=12, seed=3)


def _tiny_config(scene, out, **kw) -> TrainConfig:
    cfg = TrainConfig(data=str(scene), model="pointnet_pose", out=str(out), epochs=1,
                      batch_size=4, workers=0, progress=False, lr=1e-3,
                      model_config=ModelConfig(pretrained="none", point=PointNetConfig.small(),
                                               theta_dim=32),
                      data_config=DataConfig(image=ImageConfig.for_size(32),
                                             sampling=SamplingConfig(num_points=64)))
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def _points_by_index(loader) -> dict[int, np.ndarray]:
    out = {}
    for batch in loader:
        for i, p in zip(batch["index"].tolist(), batch["points"]):
            out[i] = p.numpy().copy()
    return out


def test_cache_with_persistent_workers_draws_fresh_points_each_epoch(scene, tmp_path):
    """--cache --workers 2: the trainer's loader keeps its workers between epochs, and each
    epoch still samples other points (the epoch travels with the sampler's keys)."""
    cfg = _tiny_config(scene, tmp_path / "run", workers=2, batch_size=3)  # 18 frames: no partial batch
    cfg.data_config.cache = True
    tr = Trainer(cfg, torch.device("cpu")).build()
    assert tr.loader.persistent_workers and tr.loader.num_workers == 2
    draws = []
    for epoch in (0, 1, 0):
        tr.sampler.set_epoch(epoch)
        tr.train_ds.set_epoch(epoch)
        draws.append(_points_by_index(tr.loader))
    assert sorted(draws[0]) == sorted(draws[1]) == list(range(len(tr.train_ds)))
    for i in draws[0]:
        assert not np.array_equal(draws[0][i], draws[1][i]), i  # a fresh draw in epoch 1
        np.testing.assert_array_equal(draws[0][i], draws[2][i])  # and seeded by the epoch
    # the fault it fixes: plain indices + set_epoch on the main process's copy never reach
    # persistent workers, which keep drawing epoch 0's points
    ds = tr.train_ds
    plain = DataLoader(ds, batch_size=4, num_workers=2, persistent_workers=True,
                       worker_init_fn=worker_init)
    ds.set_epoch(0)
    first = _points_by_index(plain)
    ds.set_epoch(1)
    again = _points_by_index(plain)
    assert all(np.array_equal(first[i], again[i]) for i in first)


def test_metrics_csv_has_one_header_and_the_plot_draws_validation(scene, tmp_path, monkeypatch):
    out = tmp_path / "curves"
    assert main(["train", "--data", str(scene), "--model", "pointnet_pose", "--epochs", "3",
                 "--val-every", "2", "--out", str(out), *TINY]) == 0
    with open(out / "metrics.csv", newline="") as f:
        lines = list(csv.reader(f))
    assert tuple(lines[0]) == COLUMNS and all(len(r) == len(COLUMNS) for r in lines[1:])
    rows = [dict(zip(lines[0], r)) for r in lines[1:]]
    assert [r["epoch"] for r in rows] == ["1", "2", "3"]
    assert rows[0]["val_median_translation_m"] == ""  # epoch 1: no validation, empty cells
    val = [(int(r["epoch"]), float(r["val_median_translation_m"])) for r in rows[1:]]
    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figures.append(fig))
    plots.plot_training_curves(out / "metrics.csv", out / "training_curves.png")
    drawn = figures[0].axes[1].lines[0].get_xydata()
    np.testing.assert_allclose(drawn, np.array(val))


def test_old_ragged_metrics_csv_is_read_and_rewritten(tmp_path):
    path = tmp_path / "metrics.csv"
    head = "epoch,train_loss,train_samples_per_s,lr,beta,gamma,epoch_time_s"
    path.write_text(f"{head}\n1,2.0,10,0.001,0.0,-3.0,5.0\n"
                    "2,1.5,11,0.001,0.1,-2.9,0.4,7.0,0.5,8.0,0.1,0.2,0.3,6.0\n"
                    "3,1.2,12,0.001,0.2,-2.8,4.0\n")
    MetricsLog(path, keep_epochs=2)
    rows = list(csv.DictReader(open(path, newline="")))
    assert tuple(rows[0]) == COLUMNS and [r["epoch"] for r in rows] == ["1", "2"]
    assert rows[1]["val_median_translation_m"] == "0.4" and rows[1]["val_within_25cm_25deg"] == "0.3"
    assert rows[1]["epoch_time_s"] == "6.0" and rows[0]["val_median_rotation_deg"] == ""


def test_existing_run_is_refused_unless_resume_or_force(scene, tmp_path, capsys):
    """What a disk-full training leaves (best.pt and config.json, no last.pt) is not
    trained over; --force removes the run files only."""
    run = tmp_path / "crashed"
    run.mkdir()
    (run / "config.json").write_text("{}")
    (run / "best.pt").write_bytes(b"old")
    (run / "notes.txt").write_text("mine")
    args = ["train", "--data", str(scene), "--model", "pointnet_pose", "--epochs", "1",
            "--out", str(run), *TINY]
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "already holds a run (config.json, best.pt)" in err and "--force" in err
    assert (run / "best.pt").read_bytes() == b"old"
    assert main([*args, "--resume"]) == 2
    assert "last.pt: checkpoint not found (the folder holds config.json, best.pt)" in capsys.readouterr().err
    assert main([*args, "--force"]) == 0
    assert load_checkpoint(run / "best.pt")["model"] == "pointnet_pose"
    assert (run / "notes.txt").read_text() == "mine"
    (tmp_path / "file").write_text("x")
    assert main([*args[:-len(TINY) - 2], "--out", str(tmp_path / "file"), *TINY]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err


def test_grad_scaler_state_is_saved_and_restored(scene, tmp_path, monkeypatch):
    cfg = _tiny_config(scene, tmp_path / "sc")
    Trainer(cfg, torch.device("cpu")).build().run()
    ck = load_checkpoint(tmp_path / "sc" / "last.pt")
    assert "scaler" in ck
    ck["scaler"] = {"scale": 512.0, "growth_factor": 2.0, "backoff_factor": 0.5,
                    "growth_interval": 2000, "_growth_tracker": 7}
    save_checkpoint(tmp_path / "sc" / "last.pt", {k: v for k, v in ck.items() if k != "format"})
    loaded = []
    monkeypatch.setattr(torch.amp.GradScaler, "load_state_dict", lambda self, sd: loaded.append(sd))
    Trainer(_tiny_config(scene, tmp_path / "sc", epochs=2, resume=True), torch.device("cpu")).build()
    assert loaded == [ck["scaler"]]


@pytest.mark.parametrize("flag,value,expected", [
    ("--epochs", "0", "expected an integer >= 1, got '0'"),
    ("--epochs", "-3", "expected an integer >= 1, got '-3'"),
    ("--val-fraction", "-0.5", "expected a number in (0, 1), got '-0.5'"),
    ("--val-fraction", "2", "expected a number in (0, 1), got '2'"),
    ("--lr", "nan", "expected a number > 0, got 'nan'"),
    ("--dropout", "1", "expected a number in [0, 1), got '1'"),
    ("--batch-size", "2.5", "expected an integer >= 1, got '2.5'"),
    ("--seed", "-1", "expected an integer >= 0, got '-1'"),
    ("--workers", "x", "expected an integer >= 0, got 'x'"),
    ("--color-jitter", "1.5", "expected a number in [0, 1], got '1.5'"),
])
def test_numeric_train_options_are_range_checked_at_parse_time(scene, tmp_path, capsys, flag,
                                                              value, expected):
    with pytest.raises(SystemExit) as e:
        main(["train", "--data", str(scene), "--out", str(tmp_path / "never"), flag, value])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: {expected}" in err and "Traceback" not in err
    assert not (tmp_path / "never").exists()


def test_numeric_helper():
    assert numeric(int, 1)("3") == 3 and numeric(float, 0, 1, True, True)("0.5") == 0.5
    assert numeric(float)("-2.5") == -2.5
    with pytest.raises(Exception, match=r"expected a finite number, got 'inf'"):
        numeric(float)("inf")
    with pytest.raises(Exception, match=r"expected an integer <= 4, got '5'"):
        numeric(int, hi=4)("5")


@pytest.fixture
def offline_hub(tmp_path, monkeypatch):
    """A torch hub folder with no weights in it and no network."""
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    monkeypatch.setattr(backbones, "_UNAVAILABLE", {})

    def offline(self, *a, **k):
        raise OSError("network unreachable")

    monkeypatch.setattr(torchvision.models.WeightsEnum, "get_state_dict", offline)
    return tmp_path / "hub"


def test_pretrained_auto_without_weights_is_random_and_loud(offline_hub):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        trunk = ResNetTrunk("resnet18", "auto")
    assert trunk.weights == "random"
    assert any("NO IMAGENET WEIGHTS" in str(x.message) and "RANDOM INITIALISATION" in str(x.message)
               for x in w)
    with pytest.raises(PretrainedWeightsError, match="cannot be downloaded"):
        ResNetTrunk("resnet18", "imagenet")  # imagenet keeps failing clearly


def test_pretrained_auto_uses_cached_weights(offline_hub):
    ref = torchvision.models.resnet18(weights=None)
    (offline_hub / "checkpoints").mkdir(parents=True)
    torch.save(ref.state_dict(), offline_hub / "checkpoints" / "resnet18-f37072fd.pth")
    trunk = ResNetTrunk("resnet18", "auto")
    assert trunk.weights == "imagenet"
    torch.testing.assert_close(trunk.net.conv1.weight, ref.conv1.weight)


def test_pretrained_auto_is_the_default_and_recorded(scene, tmp_path, offline_hub, capsys):
    """The default run on a machine without weights trains (random init, a warning), and
    config.json, metrics.json and the report say so."""
    out = tmp_path / "auto"
    args = [a for a in TINY if a not in ("--pretrained", "none")]
    assert main(["train", "--data", str(scene), "--model", "posenet", "--epochs", "1",
                 "--out", str(out), *args]) == 0
    assert json.loads((out / "config.json").read_text())["pretrained_used"] == "random"
    assert main(["eval", "--data", str(scene), "--checkpoint", str(out / "best.pt"), "--out",
                 str(out / "ev"), "--workers", "0", "--no-progress"]) == 0
    m = json.loads((out / "ev" / "metrics.json").read_text())
    assert m["pretrained_used"] == "random" and m["model_selection_on_test"] is False
    assert main(["report", str(out / "ev")]) == 0
    assert "Image backbone initialisation: PoseNet (RGB): random." in capsys.readouterr().out
