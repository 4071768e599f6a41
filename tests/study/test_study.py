"""fusionloc study: a miniature depth-quality study end to end on the CPU, its resumption, and
the condition grammar."""

import csv
import shutil
import warnings

import pytest

from fusionloc.commands.cli import main
from fusionloc.experiments.study import StudyError, parse_condition

TINY = ["--backbone", "resnet18", "--pretrained", "none", "--feat-dim", "32", "--fusion-dim", "32",
        "--point-net", "small", "--points", "128", "--image-size", "32", "--batch-size", "8", "--workers", "0",
        "--lr", "1e-3", "--epochs", "1", "--max-train-frames", "24", "--max-val-frames", "8", "--no-progress"]


def test_condition_list_splits_on_sensor_names():
    from fusionloc.experiments.study import split_conditions

    assert split_conditions("ideal, kinect_v1@1:shadows=off,grazing=off,near,blur11,stereo") == [
        "ideal", "kinect_v1@1:shadows=off,grazing=off,near", "blur11", "stereo"]
    assert parse_condition("kinect_v1@1:shadows=off,grazing=off,near").near_mode


def test_condition_grammar():
    c = parse_condition("kinect_v1@2:shadows=off,grazing=off")
    assert (c.sensor, c.noise_scale, c.off) == ("kinect_v1", 2.0, ["shadows", "grazing"])
    assert parse_condition("kinect_v1@1:near").near_mode
    assert parse_condition("stereo").sensor == "stereo"
    with pytest.raises(StudyError, match="unknown sensor 'sonar'"):
        parse_condition("sonar")
    with pytest.raises(StudyError, match="not a number"):
        parse_condition("kinect_v1@x")
    assert parse_condition("kinect_v1:shadows=on").off == []  # 'on' leaves an effect on
    with pytest.raises(StudyError, match="EFFECT=off"):
        parse_condition("kinect_v1:shadows=maybe")
    with pytest.raises(StudyError, match="stereo takes no"):
        parse_condition("stereo@2")


def _cells(out):
    return {p.parent.parent.relative_to(out / "runs"): p.stat().st_mtime_ns
            for p in (out / "runs").glob("*/*/seed*/eval_test/metrics.json")}


def test_miniature_study_writes_every_cell_and_resumes(small_dataset, tmp_path):
    out = tmp_path / "study"
    args = ["study", "--data", str(small_dataset), "--models", "pointnet_pose,depth_posenet",
            "--depth", "ideal,kinect_v1@2:shadows=off", "--out", str(out), *TINY]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(args) == 0
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert {(r["model"], r["depth"]) for r in rows} == {
        (m, d) for m in ("pointnet_pose", "depth_posenet") for d in ("ideal", "kinect_v1@2:shadows=off")}
    for r in rows:
        assert float(r["median_translation_m"]) > 0 and float(r["median_rotation_deg"]) > 0
        assert r["seed"] == "0"
    valid = {r["depth"]: float(r["valid_depth"]) for r in rows}
    assert valid["kinect_v1@2:shadows=off"] < valid["ideal"]  # Kinect holes are real
    assert (out / "results.md").read_text().count("|") > 10
    assert (out / "results.png").read_bytes()[:4] == b"\x89PNG"
    # the degraded dataset was made once, from the ideal depth, with the effect switched off
    manifest = (out / "datasets" / "kinect_v1@2_shadows=off" / "manifest.json").read_text()
    assert '"shadows"' in manifest

    # resumed: nothing finished is redone
    before = _cells(out)
    assert len(before) == 4
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(args) == 0
    assert _cells(out) == before
    # a cell that was interrupted (no evaluation yet) is the only one redone
    victim = next(iter(before))
    shutil.rmtree(out / "runs" / victim / "eval_test")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(args) == 0
    after = _cells(out)
    assert after.keys() == before.keys()
    assert [k for k in before if after[k] != before[k]] == [victim]


def test_study_needs_a_simloc_dataset(tmp_path, capsys):
    (tmp_path / "d").mkdir()
    assert main(["study", "--data", str(tmp_path / "d"), "--depth", "ideal", "--out", str(tmp_path / "o"),
                 *TINY]) == 2
    assert "not a simloc dataset" in capsys.readouterr().err
