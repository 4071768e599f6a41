"""fusionloc study: a miniature depth-quality study end to end on the CPU, its resumption, and
the condition grammar."""

import csv
import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from fusionloc.commands.cli import main
from fusionloc.experiments.study import StudyError, parse_condition

TINY = ["--backbone", "resnet18", "--pretrained", "none", "--feat-dim", "32", "--fusion-dim", "32",
        "--point-net", "small", "--points", "128", "--image-size", "32", "--batch-size", "8", "--workers", "0",
        "--lr", "1e-3", "--epochs", "1", "--max-train-frames", "24", "--max-val-frames", "8", "--no-progress",
        "--no-figures"]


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


def test_ideal_is_made_unless_the_source_already_is_ideal_at_its_defaults(tmp_path):
    from fusionloc.experiments.study import _already_ideal, parse_condition

    def source(name, **params):
        d = tmp_path / str(len(list(tmp_path.iterdir())))
        d.mkdir()
        (d / "manifest.json").write_text(json.dumps({"sensor": {"name": name, "params": params}}))
        return d

    from simloc.sensors.base import get_sensor

    defaults = get_sensor("ideal").params()
    assert _already_ideal(source("ideal", **defaults), parse_condition("ideal"))
    assert not _already_ideal(source("ideal", **{**defaults, "max_depth": 3.5}), parse_condition("ideal"))
    assert not _already_ideal(source("kinect_v1"), parse_condition("ideal"))
    assert not _already_ideal(source("ideal", **defaults), parse_condition("kinect_v1"))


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
    assert not list((out / "runs").rglob("*.png"))  # --no-figures: the cells draw none, results.png is drawn
    # `ideal` on a dataset rendered ideal is that dataset: no copy is made, its cells train on it
    assert not (out / "datasets" / "ideal").exists()
    cfg = json.loads((out / "runs" / "ideal" / "pointnet_pose" / "seed0" / "config.json").read_text())
    assert Path(cfg["data"]).resolve() == small_dataset.resolve()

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


def test_dose_axis_expands_and_named_conditions_stay():
    from fusionloc.experiments.study import split_conditions
    from fusionloc.experiments.study_results import dose_of

    conds = split_conditions("ideal,kinect_v1@0,0.5,1,2,4,8,kinect_v1@1:shadows=off,grazing=off,stereo")
    assert conds == ["ideal", "kinect_v1@0", "kinect_v1@0.5", "kinect_v1@1", "kinect_v1@2", "kinect_v1@4",
                     "kinect_v1@8", "kinect_v1@1:shadows=off,grazing=off", "stereo"]
    assert [dose_of(c) for c in conds[1:3]] == [("kinect_v1", 0.0), ("kinect_v1", 0.5)]
    assert dose_of("ideal") is None and dose_of("kinect_v1@1:shadows=off,grazing=off") is None


def test_confidence_interval_and_paired_difference():
    from fusionloc.experiments.study_results import mean_ci, paired_difference

    m, h, n = mean_ci([1.0, 2.0, 3.0])
    assert (m, n) == (2.0, 3) and h == pytest.approx(4.302653 / 3 ** 0.5, rel=1e-5)  # t(0.975, 2) s / sqrt(n)
    assert mean_ci([5.0])[2] == 1 and mean_ci([])[2] == 0
    # seeds differ a lot, the condition adds exactly 0.1 m to each: paired, the interval is 0.1 +- 0
    base = {0: 0.3, 1: 0.9, 2: 0.5}
    rows = [{"model": "m", "depth": d, "labels": "exact", "seed": s, "median_translation_m": v + add}
            for d, add in (("ideal", 0.0), ("kinect_v1@4", 0.1)) for s, v in base.items()]
    rows.append({"model": "m", "depth": "kinect_v1@4", "labels": "exact", "seed": 7, "median_translation_m": 9.0})
    d, h, n = paired_difference(rows, "m", "kinect_v1@4", "ideal", "exact", "median_translation_m")
    assert n == 3 and d == pytest.approx(0.1) and h == pytest.approx(0.0, abs=1e-9)  # seed 7 has no pair


def test_label_drift_is_smooth_has_the_asked_size_and_leaves_test_poses_exact(tmp_path):
    from fusionloc.data.testing import tour_poses, write_box_dataset
    from fusionloc.errors import ConfigError
    from fusionloc.experiments.labels import drift_poses, make_label_dataset, parse_labels
    from simloc.format import read_pose

    labs = parse_labels("exact,drift:5cm,2deg")
    assert [lab.label for lab in labs] == ["exact", "drift:5cm,2deg"]
    assert (labs[1].drift_m, labs[1].drift_deg) == (0.05, 2.0)
    with pytest.raises(ConfigError, match="drift"):
        parse_labels("drift:5")
    T = tour_poses(400, np.random.default_rng(0))
    D = drift_poses(T, 0.05, 2.0, seed=0, sequence=1)
    e = np.linalg.norm(D[:, :3, 3] - T[:, :3, 3], axis=1)
    R = np.einsum("nij,nkj->nik", D[:, :3, :3], T[:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert np.median(e) == pytest.approx(0.05, rel=1e-6) and np.median(ang) == pytest.approx(2.0, rel=1e-3)
    step = np.linalg.norm(np.diff(D[:, :3, 3] - T[:, :3, 3], axis=0), axis=1)
    assert step.max() < 0.1 * np.median(e) * 4  # drift, not jitter: a frame moves it by well under its size
    assert np.array_equal(drift_poses(T, 0.05, 2.0, 0, 1), D)  # seeded
    src = write_box_dataset(tmp_path / "box", frames=6, seed=2)
    (src / "manifest.json").write_text('{"complete": true, "scene": "box"}')
    out = make_label_dataset(src, labs[1], tmp_path / "drift", seed=0)
    for s, moved in ((1, True), (2, True), (3, False)):
        a = read_pose(src / f"seq-{s:02d}" / "frame-000002.pose.txt")
        b = read_pose(out / f"seq-{s:02d}" / "frame-000002.pose.txt")
        assert (not np.allclose(a, b)) == moved
    assert (out / "seq-03" / "frame-000002.depth.png").read_bytes() == \
        (src / "seq-03" / "frame-000002.depth.png").read_bytes()


@pytest.mark.slow
def test_sharded_study_with_labels_and_refine_collects_every_cell(small_dataset, tmp_path):
    out = tmp_path / "sh"
    args = ["study", "--data", str(small_dataset), "--models", "pointnet_pose", "--depth", "ideal,kinect_v1@2",
            "--labels", "exact,drift:5cm,2deg", "--seeds", "2", "--refine", "icp", "--out", str(out), *TINY]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(args + ["--shard", "1/3"]) == 0
        assert not (out / "results.csv").exists()  # a shard writes its cells only
        assert main(args + ["--shard", "2/3"]) == 0
        assert main(args + ["--shard", "3/3"]) == 0
        assert main(["study", "--collect", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 2 * 2 * 2  # depth x labels x seeds
    assert {(r["depth"], r["labels"], r["seed"]) for r in rows} == {
        (d, lab, s) for d in ("ideal", "kinect_v1@2") for lab in ("exact", "drift:5cm,2deg") for s in ("0", "1")}
    for r in rows:
        assert 0 <= float(r["refine_converged"]) <= 1 and float(r["refined_median_translation_m"]) >= 0
    md = (out / "results.md").read_text()
    assert "±" in md and "Difference to `ideal`" in md and "label drift" in md and "after ICP" in md
    assert (out / "results.png").read_bytes()[:4] == b"\x89PNG"
    # the drift labels changed the training poses only
    drift_ds = out / "datasets" / "ideal__labels_drift_5cm_2deg"
    assert json.loads((drift_ds / "manifest.json").read_text())["labels"]["test"] == "exact"


def test_collect_writes_tables_from_finished_cells_only(tmp_path, capsys):
    out = tmp_path / "st"
    spec = {"data": "x", "models": ["m1", "m2"], "depth": ["ideal", "kinect_v1@1", "stereo"],
            "labels": ["exact", "drift:5cm,2deg"], "reference": "ideal", "refine": None, "seeds": 3, "train": {}}
    (out).mkdir()
    (out / "study.json").write_text(json.dumps(spec))
    rng = np.random.default_rng(0)
    n = 0
    for d, add in (("ideal", 0.0), ("kinect_v1@1", 0.05), ("stereo", 0.3)):
        for lab in spec["labels"]:
            for m in spec["models"]:
                for seed in range(3 if d != "stereo" else 2):  # one stereo cell per model is unfinished
                    run = out / "runs" / f"{d}_{lab}" / m / f"seed{seed}"
                    run.mkdir(parents=True)
                    t = 0.4 + 0.1 * seed + add + (0.02 if lab != "exact" else 0.0)
                    row = {"model": m, "depth": d, "labels": lab, "seed": seed, "median_translation_m": t,
                           "median_rotation_deg": 8 + rng.normal(), "valid_depth": 0.9}
                    if (m, d) == ("m2", "ideal"):  # an older row: the selection comes from its metrics.json
                        (run / "eval_test").mkdir()
                        (run / "eval_test" / "metrics.json").write_text(json.dumps(
                            {"val_split": "test", "model_selection_on_test": True, "pretrained_used": "none"}))
                    else:
                        row.update(val_split="heldout", model_selection_on_test=False, pretrained_used="none",
                                   validation="training sequence 3 held out whole")
                    (run / "row.json").write_text(json.dumps(row))
                    if (m, d, lab, seed) == ("m1", "ideal", "exact", 0):  # evaluated with ICP before the
                        (run / "eval_test_icp").mkdir()                      # success metrics existed
                        (run / "eval_test_icp" / "predictions.csv").write_text(
                            "translation_error_refined_m,rotation_error_refined_deg\n"
                            "0.002,0.1\n0.004,0.3\n0.5,20\n")
                    n += 1
    assert main(["study", "--collect", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == n == 32
    got = {(r["model"], r["depth"], r["labels"], r["seed"]): r["refined_success_median_translation_m"] for r in rows}
    assert float(got[("m1", "ideal", "exact", "0")]) == pytest.approx(0.003)
    assert got[("m1", "ideal", "exact", "1")] == ""
    md = (out / "results.md").read_text()
    # kinect_v1@1 adds exactly 0.05 m on every seed: paired, its difference is 0.05 +- 0, bold
    assert "**+0.050 ± 0.000 (n=3)**" in md
    assert "+0.300 ± 0.000 (n=2)" in md  # stereo: only the seeds both cells have
    assert "label drift" in md and "+0.020 ± 0.000 (n=3)" in md
    # where best.pt was selected is said, and cells selected on the test split are marked
    assert "selected on: test; training sequence 3 held out whole." in md
    assert "† best.pt selected on the test split" in md
    ideal_rows = [line for line in md.splitlines() if line.startswith("| ideal | 90 % |")]
    assert ideal_rows and all(c.strip().endswith("†") == (k == 3)
                              for line in ideal_rows for k, c in enumerate(line.split("|")[1:-1]) if k >= 2)
    assert {r["model_selection_on_test"] for r in rows if r["model"] == "m2" and r["depth"] == "ideal"} == {"True"}
    assert (out / "results.png").read_bytes()[:4] == b"\x89PNG"
    # another reference, for the collected tables only
    assert main(["study", "--collect", str(out), "--reference", "kinect_v1@1"]) == 0
    md = (out / "results.md").read_text()
    assert "Difference to `kinect_v1@1`" in md and "**-0.050 ± 0.000 (n=3)**" in md
    assert main(["study", "--collect", str(out), "--reference", "blur11"]) == 2
    assert "not one of the study's depth conditions" in capsys.readouterr().err
    assert main(["study", "--collect", str(tmp_path / "nothing")]) == 2
    assert "no study.json" in capsys.readouterr().err
