"""The standing fuzz test of the `fusionloc` command line: a table of bad inputs (issue 12's
cases and the ones handled before), each run in-process through `fusionloc.commands.cli.main`.
Every case must exit with status 2, print exactly one line on stderr that names the flag or
file, show no traceback, and leave the working folder (inputs and outputs) unchanged."""

from __future__ import annotations

import errno
import hashlib
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from fusionloc.commands.cli import main
from fusionloc.data.dataset import DataConfig
from fusionloc.data.poses import PoseNormalization
from fusionloc.data.testing import write_box_dataset
from fusionloc.models import ModelConfig, build_model
from fusionloc.models.checkpoint import save_checkpoint
from fusionloc.models.pointnet2 import PointNetConfig
from simloc.format import read_camera_json, write_color_png, write_depth_png

TINY = ["--backbone", "resnet18", "--pretrained", "none", "--feat-dim", "16", "--fusion-dim", "16",
        "--point-net", "small", "--points", "64", "--image-size", "32", "--batch-size", "4",
        "--workers", "0", "--no-progress"]


def tiny_checkpoint(path: Path, scene: Path, model: str = "fusionloc", **overrides) -> Path:
    """An untrained but complete checkpoint (what `fusionloc train` writes), made in well under
    a second; `overrides` replace fields to make it malformed."""
    mcfg = ModelConfig(backbone="resnet18", pretrained="none-quiet", feat_dim=16, fusion_dim=16,
                       point=PointNetConfig.small())
    net = build_model(model, mcfg)
    dcfg = DataConfig()
    dcfg.image.resize, dcfg.image.crop = 36, 32
    dcfg.sampling.num_points = 64
    ck = {"model": model, "model_config": mcfg.to_dict(), "data_config": dcfg.to_dict(),
          "normalization": PoseNormalization((0.0, 0.0, 1.0), 1.0).to_dict(),
          "rig": read_camera_json(scene / "camera.json").to_json(),
          "state_dict": net.state_dict(), "epoch": 0, "seed": 0}
    ck.update(overrides)
    save_checkpoint(path, ck)
    return path


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """Inputs shared by all cases (never written by them): a box scene, a checkpoint, frames."""
    root = tmp_path_factory.mktemp("fuzz")
    scene = write_box_dataset(root / "box", frames=3, seed=3)
    (root / "run").mkdir()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ck = tiny_checkpoint(root / "run" / "best.pt", scene)
        tiny_checkpoint(root / "bad_norm.pt", scene, normalization=[0, 0, 1])
        tiny_checkpoint(root / "bad_mcfg.pt", scene, model_config={"backbone": "resnet18", "colour": 1})
    torch.save({"weights": torch.zeros(1)}, root / "other.pt")
    (root / "corrupt.pt").write_bytes(b"\x00not a checkpoint")
    # a colour image of another size than the depth image and camera.json (80x60)
    write_color_png(root / "big.color.png", np.zeros((90, 120, 3), np.uint8))
    write_depth_png(root / "big.depth.png", np.ones((90, 120), np.float32))
    bigc = write_box_dataset(root / "bigcolour", frames=2, seed=4)
    write_color_png(bigc / "seq-03" / "frame-000001.color.png", np.zeros((60, 100, 3), np.uint8))
    # metrics.json of the wrong shape
    for name, obj in {"list": [1, 2], "str_field": {"frames": 3, "median_translation_m": "0.1",
                                                    "median_rotation_deg": 1.0, "mean_translation_m": 0.1,
                                                    "mean_rotation_deg": 1.0},
                      "missing": {"frames": 3, "median_translation_m": 0.1}}.items():
        (root / "metrics" / name).mkdir(parents=True)
        (root / "metrics" / name / "metrics.json").write_text(json.dumps(obj))
    (root / "metrics" / "notjson").mkdir()
    (root / "metrics" / "notjson" / "metrics.json").write_text("{nope")
    # something that looks like a simloc dataset to `fusionloc study` (it fails before using it)
    (root / "simds").mkdir()
    (root / "simds" / "manifest.json").write_text(json.dumps({"complete": True}))
    (root / "afile").write_text("I am a file\n")
    # issue 23: maps, study folders and a second dataset
    (root / "maps" / "adir").mkdir(parents=True)
    (root / "maps" / "garbage.ply").write_text("not a mesh\n")
    (root / "maps" / "other.ply").write_text("ply\n")  # refused by its TWIN.json before it is read
    (root / "maps" / "other.json").write_text(json.dumps({"format": "simloc-twin", "mesh": "other.ply",
                                                          "world_frame": "scene:elsewhere@0123",
                                                          "source": {"data": "elsewhere"}}))
    # issue 20 §4: twins given to `fusionloc study --twin` (the box scene is in world frame folder:box, test sequence 3)
    ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n" \
          "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    box_camera = json.loads((scene / "camera.json").read_text())
    other_rig = {**box_camera, "depth": {"fx": 50.0, "fy": 50.0, "cx": 40.0, "cy": 30.0}}
    for name, seqs, camera in (("twin", [1, 2], box_camera), ("leaky", [1, 2, 3], box_camera),
                               ("rig", [1, 2], other_rig), ("plain", None, None)):
        (root / "maps" / f"{name}.ply").write_text(ply)
        if seqs is not None:
            (root / "maps" / f"{name}.json").write_text(json.dumps(
                {"format": "simloc-twin", "mesh": f"{name}.ply", "world_frame": "folder:box",
                 "source": {"data": str(scene), "split": "train", "sequences": seqs}, "camera": camera}))
    for name, text in {"truncated": '{"depth": 5', "typed": json.dumps({"models": ["posenet"], "depth": 7, "seeds": 1}),
                       "seeds0": json.dumps({"models": ["posenet"], "depth": ["ideal"], "seeds": 0})}.items():
        (root / "studies" / name).mkdir(parents=True)
        (root / "studies" / name / "study.json").write_text(text)
    (root / "studies" / "mixed").mkdir()  # a shard of a study of two other conditions ran here
    (root / "studies" / "mixed" / "study.json").write_text(json.dumps(
        {"data": str((root / "simds").resolve()), "models": ["posenet"], "depth": ["ideal", "blur11"],
         "labels": ["exact"], "reference": "ideal", "refine": None, "seeds": 1}))
    return {"root": root, "scene": scene, "ck": ck, "bigc": bigc}


def _snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): (hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() else "dir")
            for p in sorted(root.rglob("*"))}


S, C, R = "{scene}", "{ck}", "{root}"
# (id, argv, text the one stderr line must contain)
CASES = [
    # eval: numeric options out of range, at parse time
    ("eval-batch-0", ["eval", "--data", S, "--checkpoint", C, "--batch-size", "0"], "--batch-size"),
    ("eval-batch-abc", ["eval", "--data", S, "--checkpoint", C, "--batch-size", "abc"], "--batch-size"),
    ("eval-workers-neg", ["eval", "--data", S, "--checkpoint", C, "--workers", "-1"], "--workers"),
    ("eval-max-frames-0", ["eval", "--data", S, "--checkpoint", C, "--max-frames", "0"], "--max-frames"),
    ("eval-split", ["eval", "--data", S, "--checkpoint", C, "--split", "val"], "--split"),
    ("eval-no-data", ["eval", "--checkpoint", C], "--data"),
    # eval: checkpoints that are not
    ("eval-ckpt-folder", ["eval", "--data", S, "--checkpoint", f"{R}/run"], "run: is a folder"),
    ("eval-ckpt-missing", ["eval", "--data", S, "--checkpoint", f"{R}/nope.pt"], "nope.pt: checkpoint not found"),
    ("eval-ckpt-corrupt", ["eval", "--data", S, "--checkpoint", f"{R}/corrupt.pt"], "corrupt.pt: cannot read"),
    ("eval-ckpt-foreign", ["eval", "--data", S, "--checkpoint", f"{R}/other.pt"], "other.pt: not a fusionloc"),
    ("eval-ckpt-norm-list", ["eval", "--data", S, "--checkpoint", f"{R}/bad_norm.pt"],
     "bad_norm.pt: field 'normalization'"),
    ("eval-ckpt-bad-config", ["eval", "--data", S, "--checkpoint", f"{R}/bad_mcfg.pt"],
     "bad_mcfg.pt: field 'model_config'"),
    # eval: data and output
    ("eval-data-missing", ["eval", "--data", f"{R}/nodata", "--checkpoint", C], "nodata"),
    ("eval-out-is-file", ["eval", "--data", S, "--checkpoint", C, "--out", f"{R}/afile"], "--out"),
    ("eval-out-under-file", ["eval", "--data", S, "--checkpoint", C, "--out", f"{R}/afile/ev"], "--out"),
    ("eval-out-readonly-fs", ["eval", "--data", S, "--checkpoint", C, "--out", "/proc/fusionloc-ev"], "--out"),
    ("eval-colour-size", ["eval", "--data", "{bigc}", "--checkpoint", C, "--workers", "0", "--no-progress",
                          "--out", f"{R}/ev"], "frame-000001.color.png: colour image is 100x60"),
    # report: metrics.json of the wrong shape
    ("report-list", ["report", f"{R}/metrics/list", "--out", f"{R}/rep"], "metrics.json: expected an object"),
    ("report-str-field", ["report", f"{R}/metrics/str_field", "--out", f"{R}/rep"],
     "field 'median_translation_m' must be a number"),
    ("report-missing-field", ["report", f"{R}/metrics/missing", "--out", f"{R}/rep"],
     "field 'median_rotation_deg' is missing"),
    ("report-not-json", ["report", f"{R}/metrics/notjson", "--out", f"{R}/rep"], "metrics.json: cannot read"),
    ("report-nothing", ["report", f"{R}/nothing"], "nothing: neither a folder"),
    # predict: sizes and inputs
    ("predict-colour-size", ["predict", "--checkpoint", C, "--color", f"{R}/big.color.png", "--depth",
                             f"{S}/seq-01/frame-000000.depth.png"], "big.color.png: colour image is 120x90"),
    ("predict-depth-size", ["predict", "--checkpoint", C, "--color", f"{S}/seq-01/frame-000000.color.png",
                            "--depth", f"{R}/big.depth.png"], "big.depth.png: depth is 120x90"),
    ("predict-no-colour", ["predict", "--checkpoint", C, "--depth", f"{S}/seq-01/frame-000000.depth.png"],
     "needs --color"),
    ("predict-ckpt-folder", ["predict", "--checkpoint", f"{R}/run", "--color", f"{R}/big.color.png"],
     "run: is a folder"),
    ("predict-colour-missing", ["predict", "--checkpoint", C, "--color", f"{R}/nope.png", "--depth",
                                f"{S}/seq-01/frame-000000.depth.png"], "nope.png"),
    # study: models, conditions and numbers before anything is degraded
    ("study-models", ["study", "--data", f"{R}/simds", "--models", "atloc", "--depth", "ideal",
                      "--out", f"{R}/st", *TINY], "--models: unknown model 'atloc'"),
    ("study-models-empty", ["study", "--data", f"{R}/simds", "--models", ",", "--depth", "ideal",
                            "--out", f"{R}/st", *TINY], "--models"),
    ("study-depth", ["study", "--data", f"{R}/simds", "--models", "posenet", "--depth", "sonar",
                     "--out", f"{R}/st", *TINY], "unknown sensor 'sonar'"),
    ("study-seeds-0", ["study", "--data", f"{R}/simds", "--seeds", "0", "--out", f"{R}/st", *TINY], "--seeds"),
    ("study-degrade-workers", ["study", "--data", f"{R}/simds", "--degrade-workers", "-2", "--out",
                               f"{R}/st", *TINY], "--degrade-workers"),
    ("study-not-simloc", ["study", "--data", S, "--depth", "ideal", "--out", f"{R}/st", *TINY],
     "not a simloc dataset"),
    ("study-out-file", ["study", "--data", f"{R}/simds", "--models", "posenet", "--depth", "ideal",
                        "--out", f"{R}/afile", *TINY], "--out"),
    # demo: everything checked before rendering
    ("demo-models", ["demo", "--models", "fusionloc,atloc", "--out", f"{R}/demo"], "--models: unknown model"),
    ("demo-frames-0", ["demo", "--frames", "0", "--out", f"{R}/demo"], "--frames"),
    ("demo-frames-few", ["demo", "--frames", "3", "--sequences", "4", "--out", f"{R}/demo"], "--frames 3"),
    ("demo-sequences-1", ["demo", "--sequences", "1", "--out", f"{R}/demo"], "--sequences"),
    ("demo-width-0", ["demo", "--width", "0", "--out", f"{R}/demo"], "--width"),
    ("demo-epochs-neg", ["demo", "--epochs", "-3", "--out", f"{R}/demo"], "--epochs"),
    ("demo-seed-neg", ["demo", "--seed", "-1", "--out", f"{R}/demo"], "--seed"),
    ("demo-points-nan", ["demo", "--points", "nan", "--out", f"{R}/demo"], "--points"),
    ("demo-out-file", ["demo", "--out", f"{R}/afile"], "--out"),
    # protocol and train: names checked before training (handled before issue 12)
    ("protocol-models", ["protocol", "--root", S, "--models", "atloc", "--out", f"{R}/pr", *TINY],
     "--models: unknown model 'atloc'"),
    ("protocol-out-file", ["protocol", "--root", S, "--models", "posenet", "--out", f"{R}/afile", *TINY], "--out"),
    ("train-model", ["train", "--data", S, "--model", "atloc", "--out", f"{R}/tr", *TINY], "unknown model 'atloc'"),
    ("train-init-other-model", ["train", "--data", S, "--model", "pointnet_pose", "--init", C,
                                "--out", f"{R}/tr", *TINY], "best.pt: checkpoint is of model 'fusionloc'"),
    # issue 23: labels and study.json
    ("study-labels-dots", ["study", "--data", f"{R}/simds", "--models", "posenet", "--depth", "ideal",
                           "--labels", "drift:1.2.3cm,2deg", "--out", f"{R}/st", *TINY],
     "--labels 'drift:1.2.3cm,2deg'"),
    ("study-labels-dot", ["study", "--data", f"{R}/simds", "--models", "posenet", "--depth", "ideal",
                          "--labels", "drift:.cm,2deg", "--out", f"{R}/st", *TINY], "--labels 'drift:.cm,2deg'"),
    ("study-collect-truncated", ["study", "--collect", f"{R}/studies/truncated"],
     "truncated/study.json: cannot read the study description"),
    ("study-collect-typed", ["study", "--collect", f"{R}/studies/typed"], "typed/study.json: field 'depth' must be"),
    ("study-collect-seeds0", ["study", "--collect", f"{R}/studies/seeds0"], "field 'seeds' must be at least 1"),
    ("study-mixed-shards", ["study", "--data", f"{R}/simds", "--models", "posenet", "--depth", "ideal,stereo",
                            "--shard", "2/2", "--out", f"{R}/studies/mixed", *TINY],
     "holds another study (depth: ['ideal', 'blur11'] -> ['ideal', 'stereo'])"),
    # issue 23: maps of --refine
    ("eval-map-other-frame", ["eval", "--data", S, "--checkpoint", C, "--refine", "icp", "--map", f"{R}/maps/other.ply",
                              "--out", f"{R}/ev"], "a twin in world frame 'scene:elsewhere@0123'"),
    ("eval-map-missing", ["eval", "--data", S, "--checkpoint", C, "--refine", "icp", "--map", f"{R}/maps/nope.ply",
                          "--out", f"{R}/ev"], "nope.ply: file not found"),
    ("eval-map-garbage", ["eval", "--data", S, "--checkpoint", C, "--refine", "icp", "--map",
                          f"{R}/maps/garbage.ply", "--out", f"{R}/ev"], "garbage.ply: not a PLY file"),
    ("eval-map-folder", ["eval", "--data", S, "--checkpoint", C, "--refine", "icp", "--map", f"{R}/maps/adir",
                         "--out", f"{R}/ev"], "adir: is a folder"),
    ("eval-map-no-refine", ["eval", "--data", S, "--checkpoint", C, "--map", f"{R}/maps/other.ply", "--out",
                            f"{R}/ev"], "only used with --refine icp"),
    ("predict-map-no-refine", ["predict", "--checkpoint", C, "--depth", f"{S}/seq-01/frame-000000.depth.png",
                               "--map", f"{R}/maps/other.ply"], "only used with --refine icp"),
    # issue 20 §4: depth by counterfactual on a recording (`--twin`), refused before anything is rendered
    ("study-twin-needed", ["study", "--data", S, "--depth", "real,twin:ideal", "--out", f"{R}/st", *TINY],
     "depth condition 'twin:ideal' needs --twin TWIN.ply"),
    ("study-twin-missing", ["study", "--data", S, "--twin", f"{R}/maps/nope.ply", "--depth", "twin:ideal", "--out",
                            f"{R}/st", *TINY], "nope.ply: file not found"),
    ("study-twin-folder", ["study", "--data", S, "--twin", f"{R}/maps/adir", "--depth", "twin:ideal", "--out",
                           f"{R}/st", *TINY], "adir: is a folder"),
    ("study-twin-garbage", ["study", "--data", S, "--twin", f"{R}/maps/garbage.ply", "--depth", "twin:ideal", "--out",
                            f"{R}/st", *TINY], "garbage.ply: not a readable triangle mesh"),
    ("study-twin-plain-mesh", ["study", "--data", S, "--twin", f"{R}/maps/plain.ply", "--depth", "twin:ideal",
                               "--out", f"{R}/st", *TINY], "plain.ply: not a digital twin"),
    ("study-twin-leaky", ["study", "--data", S, "--twin", f"{R}/maps/leaky.ply", "--depth", "real,twin:ideal",
                          "--out", f"{R}/st", *TINY], "fused from sequence(s) [3]"),
    ("study-twin-rig", ["study", "--data", S, "--twin", f"{R}/maps/rig.ply", "--depth", "twin:ideal", "--out",
                        f"{R}/st", *TINY], "its depth camera (fx, fy, cx, cy)"),
    ("study-twin-sensor", ["study", "--data", S, "--twin", f"{R}/maps/twin.ply", "--depth", "real,twin:sonar",
                           "--out", f"{R}/st", *TINY], "depth condition 'twin:sonar': unknown sensor 'sonar'"),
    ("study-twin-degrade-real", ["study", "--data", S, "--twin", f"{R}/maps/twin.ply", "--depth", "real,kinect_v1@1",
                                 "--out", f"{R}/st", *TINY], "no ideal depth to degrade for 'kinect_v1@1'"),
    ("study-twin-world", ["study", "--data", "{bigc}", "--twin", f"{R}/maps/twin.ply", "--depth", "twin:ideal",
                          "--out", f"{R}/st", *TINY], "but --data"),
    # issue 23: extra training data
    ("train-extra-is-data", ["train", "--data", S, "--extra-train", S, "--model", "pointnet_pose", "--out",
                             f"{R}/tr", *TINY], "the same folder as --data"),
    ("train-extra-twice", ["train", "--data", S, "--extra-train", "{bigc}", "--extra-train", "{bigc}/.", "--model",
                           "pointnet_pose", "--out", f"{R}/tr", *TINY], "the same folder as --extra-train"),
    ("train-ratio-alone", ["train", "--data", S, "--extra-ratio", "0.5", "--model", "pointnet_pose", "--out",
                           f"{R}/tr", *TINY], "--extra-ratio needs --extra-train"),
    ("train-ratio-range", ["train", "--data", S, "--extra-train", "{bigc}", "--extra-ratio", "1.5", "--model",
                           "pointnet_pose", "--out", f"{R}/tr", *TINY], "argument --extra-ratio"),
    ("train-ratio-batch", ["train", "--data", S, "--extra-train", "{bigc}", "--extra-ratio", "0.9", "--model",
                           "pointnet_pose", "--out", f"{R}/tr", *TINY], "leaves no real frame in some batches"),
    ("no-command", [], "COMMAND"),
    ("unknown-command", ["fly"], "fly"),
]


def _fill(argv: list[str], base: dict) -> list[str]:
    return [a.format(**{k: str(v) for k, v in base.items()}) for a in argv]


@pytest.mark.parametrize("argv,expect", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_clear_line(base, argv, expect, capsys):
    before = _snapshot(base["root"])
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            rc = main(_fill(argv, base))
        except SystemExit as e:  # argparse
            rc = e.code
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert _fill([expect], base)[0] in lines[0], err
    assert _snapshot(base["root"]) == before, "the working folder changed"


def test_a_checkpoint_of_another_world_frame_is_said_and_recorded(base, tmp_path, capsys):
    """A model trained in another scene's world frame, evaluated on --data (issue 23, item 11)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ck = tiny_checkpoint(tmp_path / "other.pt", base["scene"], world_frame="scene:elsewhere@0")
        capsys.readouterr()
        assert main(["eval", "--data", str(base["scene"]), "--checkpoint", str(ck), "--out", str(tmp_path / "ev"),
                     "--workers", "0", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "was trained in world frame 'scene:elsewhere@0'" in err and "another scene or world frame" in err
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["world_frame_mismatch"] is True and m["train_world_frame"] == "scene:elsewhere@0"
    assert m["data_world_frame"] == f"folder:{base['scene'].resolve().name}"


def test_a_run_stopped_before_its_first_checkpoint_starts_again(base, tmp_path, monkeypatch, capsys):
    """A full disk at the first checkpoint leaves config.json (issue 23, item 16): the same command
    and --resume both start the run again, without --force."""
    run = tmp_path / "tr"
    argv = ["train", "--data", str(base["scene"]), "--model", "pointnet_pose", "--epochs", "1", "--out", str(run),
            *TINY]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with monkeypatch.context() as m:
            m.setattr("fusionloc.training.train.save_checkpoint", _full)
            assert main(argv) == 2
        assert (run / "config.json").is_file() and not (run / "last.pt").exists()
        capsys.readouterr()
        assert main([*argv, "--resume"]) == 0
        assert "holds no checkpoint" in capsys.readouterr().err
        assert (run / "last.pt").is_file()
        rows = (run / "metrics.csv").read_text().splitlines()
        assert len(rows) == 2, rows  # one header, one epoch: nothing of the failed run kept
        (run / "last.pt").unlink()
        (run / "best.pt").unlink()
        (run / "best.json").unlink()
        assert main(argv) == 0  # and without --resume


def _full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")  # as a write() on a full disk: no file named


def test_a_full_disk_names_the_checkpoint(base, tmp_path, monkeypatch):
    monkeypatch.setattr("fusionloc.models.checkpoint.atomic_write_bytes", _full)
    with pytest.raises(OSError, match=r"No space left on device.*: '.*last\.pt'"):
        tiny_checkpoint(tmp_path / "last.pt", base["scene"])


@pytest.mark.parametrize("command,where", [("eval", "predictions.csv'"), ("report", "rep'")])
def test_a_full_disk_names_the_file_in_one_line(base, tmp_path, monkeypatch, capsys, command, where):
    ev = tmp_path / "ev"
    if command == "report":  # a real metrics.json to report on
        assert main(["eval", "--data", str(base["scene"]), "--checkpoint", str(base["ck"]), "--out", str(ev),
                     "--workers", "0", "--no-progress"]) == 0
        monkeypatch.setattr("fusionloc.evaluation.report.atomic_write_text", _full)
        argv = ["report", str(ev), "--out", str(tmp_path / "rep")]
    else:
        monkeypatch.setattr("fusionloc.evaluation.evaluate.atomic_write_text", _full)
        argv = ["eval", "--data", str(base["scene"]), "--checkpoint", str(base["ck"]), "--out", str(ev),
                "--workers", "0", "--no-progress"]
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "No space left on device" in lines[0] and where in lines[0], lines
