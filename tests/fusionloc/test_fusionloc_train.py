"""fusionloc train / eval / predict / report / protocol on tiny synthetic scenes: files,
checkpoints, resume, fine-tuning, predict == eval, and the clear errors."""

from __future__ import annotations

import csv
import json
import logging
import warnings

import numpy as np
import pytest
import torch

from fusionloc.commands.cli import main
from fusionloc.data.poses import PoseNormalization
from fusionloc.data.reader import SevenScenesReader
from fusionloc.data.testing import write_box_dataset
from fusionloc.evaluation.report import make_table
from fusionloc.models.checkpoint import load_checkpoint
from fusionloc.training.splits import validation_split
from tests.fusionloc.conftest import TINY

pytestmark = pytest.mark.usefixtures("quiet")  # tests/fusionloc/conftest.py


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("tr") / "box", frames=12, seed=1)


@pytest.fixture(scope="module")
def run(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "fl"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["train", "--data", str(scene), "--model", "fusionloc", "--epochs", "2",
                   "--out", str(out), *TINY])
    assert rc == 0
    return out


def test_train_outputs(run, scene):
    for f in ("config.json", "metrics.csv", "last.pt", "best.pt", "best.json"):
        assert (run / f).is_file(), f
    # config.json: the options as given, the frames used and the fitted normalisation
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["model"] == "fusionloc" and cfg["model_config"]["backbone"] == "resnet18"
    assert (cfg["epochs"], cfg["batch_size"], cfg["lr"], cfg["seed"]) == (2, 8, 1e-3, 0)
    reader = SevenScenesReader(scene, "train")
    train_idx, val_idx, _ = validation_split(reader, "heldout", 0.1, None, None)
    assert cfg["data"] == str(scene) and (cfg["train_frames"], cfg["val_frames"]) == (len(train_idx), len(val_idx))
    assert cfg["data_config"]["sampling"]["num_points"] == 128
    assert cfg["data_config"]["image"]["crop"] == 32 and cfg["model_config"]["point"]["sa"][0][0] == 128
    train_t = reader.poses[train_idx, :3, 3]
    np.testing.assert_allclose(cfg["normalization"]["mean"], train_t.mean(0), atol=1e-9)
    # metrics.csv: one row per epoch, finite losses, the asked learning rate, validation errors
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert all(0 < float(r["train_loss"]) < 1e4 and float(r["lr"]) == 1e-3 for r in rows)
    assert all(0 < float(r["val_median_translation_m"]) < 10 for r in rows)
    assert all(0 <= float(r["val_within_25cm_25deg"]) <= 1 for r in rows)
    # best.json: the validation metrics of one of these epochs
    best = json.loads((run / "best.json").read_text())
    row = rows[best["epoch"] - 1]
    assert best["median_translation_m"] == pytest.approx(float(row["val_median_translation_m"]))
    assert best["frames"] == len(val_idx)
    # last.pt: the last epoch, the configuration above, the same normalisation, loadable weights
    ck = load_checkpoint(run / "last.pt", expect_model="fusionloc")
    assert ck["epoch"] == 1 and ck["model_config"]["feat_dim"] == 32
    as_json = lambda d: json.loads(json.dumps(d))  # noqa: E731 (tuples in the checkpoint, lists in JSON)
    assert as_json(ck["model_config"]) == cfg["model_config"]
    assert as_json(ck["data_config"]) == cfg["data_config"]
    norm = PoseNormalization.from_dict(ck["normalization"])
    np.testing.assert_allclose(norm.mean, train_t.mean(0), atol=1e-9)
    assert norm.scale == pytest.approx(np.sqrt(((train_t - train_t.mean(0)) ** 2).sum(1).mean()))
    from fusionloc.models.checkpoint import model_from_checkpoint

    assert all(torch.isfinite(v).all() for v in model_from_checkpoint(ck).state_dict().values()
               if v.is_floating_point())
    assert cfg["val_split"] == "heldout" and cfg["model_selection_on_test"] is False
    assert cfg["validation"]["method"] == "spread_blocks" and cfg["pretrained_used"] == "random"


def test_resume_continues_with_optimiser_state(run, scene, tmp_path):
    import shutil

    r2 = tmp_path / "resumed"
    shutil.copytree(run, r2)
    before = load_checkpoint(r2 / "last.pt")
    steps_before = before["optimizer"]["state"][0]["step"].item()
    assert main(["train", "--data", str(scene), "--model", "fusionloc", "--epochs", "3",
                 "--out", str(r2), "--resume", *TINY]) == 0
    after = load_checkpoint(r2 / "last.pt")
    assert after["epoch"] == 2
    assert after["optimizer"]["state"][0]["step"].item() == steps_before * 3 / 2  # 3 epochs
    rows = list(csv.DictReader(open(r2 / "metrics.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]


def test_a_resumed_run_ends_with_the_weights_of_one_that_never_stopped(scene, tmp_path):
    """Batches and dropout are functions of (seed, epoch): epoch 2 after --resume is the epoch 2
    of a straight run (a shuffle generator seeded once at start-up would replay epoch 1's order)."""
    args = ["train", "--data", str(scene), "--model", "pointnet_pose", "--no-progress", *TINY]
    straight, stopped = tmp_path / "straight", tmp_path / "stopped"
    assert main([*args, "--epochs", "2", "--out", str(straight)]) == 0
    assert main([*args, "--epochs", "1", "--out", str(stopped)]) == 0
    assert main([*args, "--epochs", "2", "--out", str(stopped), "--resume"]) == 0
    a, b = load_checkpoint(straight / "last.pt"), load_checkpoint(stopped / "last.pt")
    assert a["epoch"] == b["epoch"] == 1
    for k, v in a["state_dict"].items():
        assert torch.equal(v, b["state_dict"][k]), k


def test_a_run_resumes_only_with_its_own_schedule_and_a_cosine_run_only_to_its_length(run, scene, tmp_path,
                                                                                      capsys):
    """The scheduler's state in last.pt would otherwise override the command's: a constant run
    resumed as cosine would keep a constant rate, a cosine run resumed to more epochs would
    reach 0 at its old length."""
    args = ["train", "--data", str(scene), "--model", "fusionloc", "--out", str(run), "--resume", *TINY]
    capsys.readouterr()
    assert main([*args, "--epochs", "3", "--lr-schedule", "cosine"]) == 2
    assert f"{run / 'last.pt'}: trained with lr_schedule 'constant'" in capsys.readouterr().err
    cos = tmp_path / "cosine"
    base = ["train", "--data", str(scene), "--model", "pointnet_pose", "--no-progress", "--out", str(cos), *TINY]
    assert main([*base, "--epochs", "2", "--lr-schedule", "cosine"]) == 0
    lrs = [float(r["lr"]) for r in csv.DictReader(open(cos / "metrics.csv"))]
    assert lrs == pytest.approx([1e-3, 1e-3 * (1 + np.cos(np.pi / 2)) / 2])  # the rate each epoch trained at
    capsys.readouterr()
    assert main([*base, "--epochs", "3", "--lr-schedule", "cosine", "--resume"]) == 2
    assert "its cosine rate falls to 0 at epoch 2, but this run asks for --epochs 3" in capsys.readouterr().err
    assert main([*base, "--epochs", "3", "--resume"]) == 2  # the CLI's default schedule is constant
    assert "trained with lr_schedule 'cosine', but this run asks for 'constant'" in capsys.readouterr().err
    assert load_checkpoint(cos / "last.pt")["epoch"] == 1  # nothing was trained by the refused commands


def test_color_jitter_is_recorded_and_kept_by_the_run(scene, tmp_path, caplog):
    out = tmp_path / "jit"
    args = ["train", "--data", str(scene), "--model", "fusionloc", "--no-progress", "--out", str(out), *TINY]
    assert main([*args, "--epochs", "1", "--color-jitter", "0.4"]) == 0
    assert json.loads((out / "config.json").read_text())["data_config"]["image"]["color_jitter"] == 0.4
    assert load_checkpoint(out / "best.pt")["data_config"]["image"]["color_jitter"] == 0.4
    with caplog.at_level(logging.WARNING, logger="fusionloc.training.train"):
        assert main([*args, "--epochs", "2", "--resume", "--color-jitter", "0.2"]) == 0
    # a resumed run keeps its checkpoint's data options, and says which of the command's it did not use
    assert load_checkpoint(out / "last.pt")["data_config"]["image"]["color_jitter"] == 0.4
    said = [r.getMessage() for r in caplog.records if "--resume" in r.getMessage()]
    assert len(said) == 1 and "data_config.image.color_jitter 0.4 (asked 0.2)" in said[0], said
    assert "points" not in said[0]  # options given as trained are not named
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="fusionloc.training.train"):
        assert main([*args, "--epochs", "3", "--resume", "--color-jitter", "0.4"]) == 0
    assert not [r for r in caplog.records if "--resume" in r.getMessage()]


def test_eval_files_and_predict_agrees(run, scene, tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["eval", "--data", str(scene), "--checkpoint", str(run / "best.pt"),
                 "--out", str(out), "--workers", "0", "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for k in ("median_translation_m", "median_rotation_deg", "mean_translation_m",
              "mean_rotation_deg", "within_5cm_5deg", "within_10cm_10deg", "within_25cm_25deg",
              "baseline_mean_position_median_translation_m"):
        assert isinstance(m[k], float), k
    assert m["frames"] == 12 and m["model"] == "fusionloc" and m["dataset"]["synthetic"] is False
    rows = list(csv.DictReader(open(out / "predictions.csv")))
    assert len(rows) == 12 and rows[0]["frame"] == "seq-03/frame-000000"
    for png in ("error_cdf.png", "trajectory_top.png", "errors_along.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    bare = tmp_path / "bare"  # --no-figures: the same metrics and predictions, no PNG
    assert main(["eval", "--data", str(scene), "--checkpoint", str(run / "best.pt"),
                 "--out", str(bare), "--workers", "0", "--no-progress", "--no-figures"]) == 0
    assert sorted(p.name for p in bare.iterdir()) == ["metrics.json", "predictions.csv"]
    assert (bare / "predictions.csv").read_text() == (out / "predictions.csv").read_text()
    capsys.readouterr()
    stem = scene / "seq-03" / "frame-000005"
    assert main(["predict", "--checkpoint", str(run / "best.pt"), "--color",
                 f"{stem}.color.png", "--depth", f"{stem}.depth.png", "--json"]) == 0
    pred = json.loads(capsys.readouterr().out)
    row = rows[5]
    t = [float(row[k]) for k in ("tx_pred", "ty_pred", "tz_pred")]
    q = [float(row[k]) for k in ("qw_pred", "qx_pred", "qy_pred", "qz_pred")]
    np.testing.assert_allclose(pred["t"], t, atol=1e-4)
    np.testing.assert_allclose(np.abs(np.dot(pred["q_wxyz"], q)), 1.0, atol=1e-5)
    T = np.array(pred["T_world_cam"])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)


def test_report_with_paper_numbers(run, scene, tmp_path, capsys):
    ev = tmp_path / "ev2"
    assert main(["eval", "--data", str(scene), "--checkpoint", str(run / "best.pt"),
                 "--out", str(ev), "--workers", "0", "--no-progress"]) == 0
    assert main(["report", str(ev), "--out", str(tmp_path / "rep")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "FusionLoc (ours)" in md and "box" in md
    assert (tmp_path / "rep" / "report.csv").is_file()
    rows = [{"scene": "chess", "synthetic": False, "model": "fusionloc",
             "median_translation_m": 0.5, "median_rotation_deg": 9.0, "baseline_m": 1.0},
            {"scene": "fire", "synthetic": False, "model": "fusionloc",
             "median_translation_m": 0.7, "median_rotation_deg": 11.0, "baseline_m": 1.2}]
    table = make_table(rows)
    assert "FusionLoc (paper)" in table and "0.14 m, 4.79°" in table and "0.31 m, 10.70°" in table
    assert "| **average** | 0.60 m, 10.00° | 0.23 m, 7.74° |" in table
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "neither a folder nor a metrics.json" in capsys.readouterr().err


def test_init_fine_tunes_and_stores_new_normalization(run, tmp_path):
    other = write_box_dataset(tmp_path / "other", frames=6, seed=9)
    out = tmp_path / "ft"
    assert main(["train", "--data", str(other), "--model", "fusionloc", "--epochs", "1",
                 "--init", str(run / "best.pt"), "--out", str(out), "--feat-dim", "64",
                 *TINY[:4], *TINY[8:]]) == 0
    ck = load_checkpoint(out / "last.pt")
    assert ck["model_config"]["feat_dim"] == 32  # the architecture of the initial checkpoint
    reader = SevenScenesReader(other, "train")
    train_idx, _, _ = validation_split(reader, "heldout", 0.1, None, None)
    np.testing.assert_allclose(ck["normalization"]["mean"], reader.poses[train_idx, :3, 3].mean(0),
                               atol=1e-9)


def test_heldout_validation(scene, tmp_path):
    """Two training sequences of 12: 3 one-frame blocks in each validate, with a one-frame gap
    on either side (tests/fusionloc/test_splits.py has the split's properties)."""
    out = tmp_path / "ho"
    assert main(["train", "--data", str(scene), "--model", "pointnet_pose", "--epochs", "1",
                 "--val-split", "heldout", "--val-fraction", "0.25", "--out", str(out),
                 *TINY]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert (cfg["train_frames"], cfg["val_frames"]) == (6, 6)
    assert cfg["validation"]["method"] == "spread_blocks"
    assert {s: v["gap_frames"] for s, v in cfg["validation"]["sequences"].items()} == {"1": 1, "2": 1}


def test_protocol_runs_each_pair_once(tmp_path, capsys):
    root = tmp_path / "root"
    write_box_dataset(root / "s1", frames=4, seed=1)
    write_box_dataset(root / "s2", frames=4, seed=2)
    args = ["protocol", "--root", str(root), "--models", "pointnet_pose", "--epochs", "1",
            "--out", str(tmp_path / "proto"), *TINY]
    assert main(args) == 0
    md = (tmp_path / "proto" / "report.md").read_text()
    assert "| s1 " in md and "| s2 " in md and "**average**" in md
    # best.pt and last.pt side by side, selected on held-out frames, the initialisation said
    assert "PointNet-Pose (ours) | PointNet-Pose (ours, last.pt) |" in md
    assert "†" not in md and "Image backbone initialisation: PointNet-Pose: n/a." in md
    last = json.loads((tmp_path / "proto" / "s1" / "pointnet_pose" / "eval_test_last"
                       / "metrics.json").read_text())
    rows = json.loads((tmp_path / "proto" / "report.json").read_text())
    s1 = next(r for r in rows if r["scene"] == "s1")
    assert s1["last_median_translation_m"] == last["median_translation_m"]
    assert last["checkpoint_kind"] == "last" and s1["checkpoint_kind"] == "best"
    m1 = (tmp_path / "proto" / "s1" / "pointnet_pose" / "eval_test" / "metrics.json").stat()
    assert main(args) == 0  # resumable: finished pairs are skipped
    m2 = (tmp_path / "proto" / "s1" / "pointnet_pose" / "eval_test" / "metrics.json").stat()
    assert m1.st_mtime_ns == m2.st_mtime_ns


def test_selection_on_the_test_split_is_marked(scene, tmp_path, capsys):
    out = tmp_path / "ontest"
    assert main(["train", "--data", str(scene), "--model", "pointnet_pose", "--epochs", "1",
                 "--val-split", "test", "--out", str(out), *TINY]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["model_selection_on_test"] is True and cfg["validation"]["method"] == "test"
    assert main(["eval", "--data", str(scene), "--checkpoint", str(out / "best.pt"),
                 "--workers", "0", "--no-progress"]) == 0
    m = json.loads((out / "eval_test" / "metrics.json").read_text())
    assert m["model_selection_on_test"] is True and m["val_split"] == "test"
    capsys.readouterr()
    assert main(["report", str(out / "eval_test")]) == 0
    md = capsys.readouterr().out
    assert "° †" in md and "† best.pt selected on the test split" in md


def _err(capsys, argv) -> str:
    capsys.readouterr()
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err and err.count("\n") <= 2, err
    return err


def test_clear_errors(run, scene, tmp_path, capsys):
    # checkpoint of another model
    err = _err(capsys, ["train", "--data", str(scene), "--model", "pointnet_pose", "--epochs",
                        "1", "--init", str(run / "best.pt"), "--out", str(tmp_path / "x"), *TINY])
    assert "of model 'fusionloc', but 'pointnet_pose' was asked for" in err
    # corrupt checkpoint
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00not a checkpoint")
    err = _err(capsys, ["eval", "--data", str(scene), "--checkpoint", str(bad)])
    assert "bad.pt: cannot read checkpoint" in err
    torch.save({"weights": torch.zeros(1)}, tmp_path / "other.pt")
    err = _err(capsys, ["eval", "--data", str(scene), "--checkpoint", str(tmp_path / "other.pt")])
    assert "not a fusionloc checkpoint" in err
    # dataset without the requested split
    nosplit = write_box_dataset(tmp_path / "nosplit", frames=2)
    (nosplit / "TestSplit.txt").unlink()
    err = _err(capsys, ["eval", "--data", str(nosplit), "--checkpoint", str(run / "best.pt")])
    assert "TestSplit.txt: split file not found" in err and "no 'test' split" in err
    # unknown model, existing run without --resume, resume without a run
    err = _err(capsys, ["train", "--data", str(scene), "--model", "atloc", "--out",
                        str(tmp_path / "y"), *TINY])
    assert "unknown model 'atloc'; known:" in err
    err = _err(capsys, ["train", "--data", str(scene), "--out", str(run), *TINY])
    assert "already holds a run" in err
    err = _err(capsys, ["train", "--data", str(scene), "--out", str(tmp_path / "z"), "--resume",
                        *TINY])
    assert "last.pt: checkpoint not found" in err
    # ImageNet weights that cannot be had
    err = _err(capsys, ["train", "--data", str(scene), "--model", "posenet", "--out",
                        str(tmp_path / "w"), *TINY[:2], "--pretrained", "/nonexistent.pth",
                        *TINY[4:]])
    assert "nonexistent.pth: pretrained weights file not found" in err


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is present")
def test_cuda_without_gpu(scene, tmp_path, capsys):
    err = _err(capsys, ["train", "--data", str(scene), "--device", "cuda", "--out",
                        str(tmp_path / "c"), *TINY])
    assert "--device cuda was asked for but no CUDA GPU is available" in err


def test_a_non_finite_loss_stops_training_with_a_clear_error(scene, tmp_path, monkeypatch):
    from fusionloc.training.train import TrainConfig, train

    monkeypatch.setattr("fusionloc.models.losses.MapNetLoss.forward",
                        lambda self, pred, target: pred.sum() * float("nan"))
    cfg = TrainConfig(data=str(scene), model="pointnet_pose", epochs=1, out=str(tmp_path / "nan"))
    cfg.workers, cfg.progress = 0, False
    cfg.model_config.pretrained = "none"
    with pytest.raises(FloatingPointError, match="loss became nan at epoch 1"):
        train(cfg)
