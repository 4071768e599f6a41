"""examples/real_recording.py and examples/selection_check.py on a tiny box recording: the stops
of one run (budgets in the demo's optimisation steps), what each stop keeps and evaluates, that a
rerun trains nothing, and that the tables are the seeds' statistics of the evaluations on disk."""

from __future__ import annotations

import csv
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from fusionloc.data.testing import write_box_dataset
from fusionloc.experiments.study_results import mean_ci
from fusionloc.models.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.usefixtures("quiet")  # tests/fusionloc/conftest.py


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses resolve their annotations through it
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def rec():
    return _load("real_recording")


def test_stops_count_the_demo_steps(rec):
    assert rec.demo_steps() == 30 * (600 // 32)
    # 10 steps per epoch: 0.25x of 540 steps is 13.5 -> 14 epochs; two budgets on one epoch count once
    assert rec.stops([0.25, 1, 1.001, 10], 10) == [(0.25, 14), (1, 54), (10, 540)]
    with pytest.raises(SystemExit, match="positive multiples"):
        rec.floats("0,1", "--budgets")


def test_a_run_stops_keeps_and_evaluates_each_budget_and_a_rerun_trains_nothing(rec, tmp_path):
    data = write_box_dataset(tmp_path / "box", frames=40, seed=3)
    out = tmp_path / "run"
    argv = ["--data", str(data), "--out", str(out), "--models", "pointnet_pose", "--seeds", "0,1",
            "--curve", "0.01,0.02", "--budgets", "0.02", "--icp-budgets", "", "--no-progress", "--no-figures"]
    assert rec.main(argv) == 0
    rows = json.loads((out / "curve.json").read_text())["rows"]
    per_epoch = json.loads((out / "curve.json").read_text())["meta"]["steps_per_epoch"]
    assert [(r["seed"], r["epochs"]) for r in rows] == [(0, 3), (0, 5), (1, 3), (1, 5)]
    for r in rows:
        stop = Path(r["run"])
        assert r["steps"] == r["epochs"] * per_epoch
        assert int(load_checkpoint(stop / "last.pt")["epoch"]) + 1 == r["epochs"]  # this stop's own checkpoint
        best = load_checkpoint(stop / "best.pt")
        assert int(best["epoch"]) + 1 == r["best_epoch"] <= r["epochs"]
        assert best["validation"]["method"] == "spread_blocks"
        for sub, kind in (("eval_test_last", "last"), ("eval_test", "best")):
            assert not list((stop / sub).glob("*.png"))  # --no-figures: each stop's metrics, no figures
            m = json.loads((stop / sub / "metrics.json").read_text())
            assert m["split"] == "test" and m["median_translation_m"] == r[f"{kind}_median_translation_m"]
    # the tables: mean and interval over the seeds of the rows at the budget
    summary = json.loads((out / "results.json").read_text())["summary"]
    (rec1,) = summary
    m, h, n = mean_ci([r["best_median_translation_m"] for r in rows if r["epochs"] == 5])
    assert (rec1["best_median_translation_m"], rec1["best_median_translation_m_ci95"], n) == (m, h, 2)
    assert "| pointnet_pose | 0.02x" in (out / "results.md").read_text()
    assert (out / "curve.png").stat().st_size > 0 and (out / "results.png").stat().st_size > 0  # the run's own
    # a rerun: every stop is finished, nothing is trained or evaluated again
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.pt")}
    assert rec.main(argv) == 0
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.pt")} == stamps


def test_a_cosine_run_has_one_stop_whose_rate_reaches_zero_and_keeps_its_schedule(rec, tmp_path, capsys):
    data = write_box_dataset(tmp_path / "box", frames=40, seed=3)
    out = tmp_path / "run"
    argv = ["--data", str(data), "--out", str(out), "--models", "pointnet_pose", "--seeds", "0",
            "--icp-budgets", "", "--no-progress", "--no-figures"]
    with pytest.raises(SystemExit, match="one budget per run.*0.01x, 0.02x"):  # stops would sit mid-schedule
        rec.main(argv + ["--curve", "0.01,0.02", "--budgets", "0.02", "--lr-schedule", "cosine"])
    assert not (out / "runs").exists()  # refused before anything trained
    assert rec.main(argv + ["--curve", "0.02", "--budgets", "0.02", "--lr-schedule", "cosine"]) == 0
    (row,) = json.loads((out / "curve.json").read_text())["rows"]
    run = out / "runs" / "pointnet_pose" / "seed0"
    assert row["lr_schedule"] == "cosine" and json.loads((run / "config.json").read_text())["lr_schedule"] == "cosine"
    with open(run / "metrics.csv") as f:
        lr = [float(r["lr"]) for r in csv.DictReader(f)]
    assert len(lr) == row["epochs"] and all(b < a for a, b in zip(lr, lr[1:]))  # falls every epoch
    e = row["epochs"]  # the rate each epoch trained at: the recipe's 1e-3 first, near 0 in the last epoch
    assert lr[0] == pytest.approx(1e-3) and lr[-1] == pytest.approx(1e-3 * (1 + np.cos(np.pi * (e - 1) / e)) / 2)
    md = (out / "results.md").read_text()
    assert "falling to 0 over each run (cosine)" in md and f"| 0.02x ({row['steps']}), cosine |" in md
    # the same folder with the constant schedule, or with colour jitter: refused, naming the run's config
    assert rec.main(argv + ["--curve", "0.02", "--budgets", "0.03"]) == 2
    assert f"{run / 'config.json'}: lr_schedule is 'cosine'" in capsys.readouterr().err
    assert rec.main(argv + ["--curve", "0.02", "--budgets", "0.02", "--lr-schedule", "cosine",
                            "--color-jitter", "0.5"]) == 2
    assert f"{run / 'config.json'}: color_jitter is 0, but this command asks for --color-jitter 0.5" in \
        capsys.readouterr().err
    jit = {**row, "color_jitter": 0.5}  # a jittered row is marked beside its schedule
    assert rec._budget(jit) == f"0.02x ({row['steps']}), cosine, jitter 0.5"
    assert rec._recipe_mark(row, ", ") == ", cosine"


def test_selection_check_evaluates_every_epoch_and_compares_the_pick(tmp_path):
    sel = _load("selection_check")
    data = write_box_dataset(tmp_path / "box", frames=40, seed=5)
    out = tmp_path / "sel"
    assert sel.main(["--data", str(data), "--out", str(out), "--epochs", "3", "--seeds", "0",
                     "--no-progress"]) == 0
    (row,) = json.loads((out / "selection.json").read_text())["rows"]
    run = out / "pointnet_pose" / "seed0"
    test = {int(e): v["median_translation_m"] for e, v in row["test"].items()}
    assert sorted(test) == [1, 2, 3]
    for e in test:  # every epoch's own checkpoint, evaluated on the test split
        assert int(load_checkpoint(run / f"epoch-{e:03d}.pt")["epoch"]) + 1 == e
    val = {int(e): v for e, v in row["val_median_translation_m"].items()}
    assert row["picked_epoch"] == min(val, key=val.get)  # picked on validation, not on test
    assert row["ratio"] == pytest.approx(test[row["picked_epoch"]] / min(test.values()))
    assert row["within_tolerance"] == (row["ratio"] <= 1.15)
    assert np.isfinite(row["ratio"]) and row["ratio"] >= 1.0


def _fake_stops(out: Path, values: dict, old: bool = False) -> None:
    """row.json (and the run's metrics.csv) of finished 1x stops: values[(variant, seed)] is the
    best.pt median translation; the other metrics follow from it."""
    for (variant, seed), t in values.items():
        run = out / "runs" / ("" if variant == "real" else variant) / "fusionloc" / f"seed{seed}"
        stop = run / "steps-00540"
        stop.mkdir(parents=True)
        (run / "metrics.csv").write_text("epoch,val_median_translation_m,val_median_rotation_deg\n1,0.3,9.0\n")
        row = {"model": "fusionloc", "variant": variant, "seed": seed, "multiple": 1.0, "epochs": 54, "steps": 540,
               "steps_before": 0, "best_epoch": 50, "floor_mean_position_m": 0.49, "test_frames": 200,
               "run": str(stop), "best_median_translation_m": t, "best_median_rotation_deg": 10.0 + t,
               "best_within_25cm_25deg": 1 - t, "last_median_translation_m": t + 0.01,
               "last_median_rotation_deg": 11.0, "last_within_25cm_25deg": 0.5}
        if variant == "real" and old:
            del row["variant"]  # a row written before variants existed: real only
        (stop / "row.json").write_text(json.dumps(row))


def test_publish_adds_a_sessions_rows_and_keeps_the_others(rec, tmp_path):
    meta = {"data": "rec", "batch_size": 32, "train_frames": 350, "steps_per_epoch": 10}
    published, new = tmp_path / "published", tmp_path / "new"
    _fake_stops(published, {("real", 0): 0.35, ("real", 1): 0.37, ("real+twin", 0): 0.33, ("real+twin", 1): 0.34},
                old=True)
    rec.write_outputs(published, [1.0], meta)  # tables published before sessions: no session column
    _fake_stops(new, {("real", 0): 0.40, ("real", 1): 0.30, ("real+twin", 0): 0.20, ("real+twin", 1): 0.25})
    before = json.loads((published / "results.json").read_text())
    with pytest.raises(rec.FusionlocError, match="--published-session"):
        rec.publish(new, published, [1.0], meta, "7")
    for _ in range(2):  # publishing the same session again replaces its rows
        rec.publish(new, published, [1.0], meta, "7", untagged="6")
        res = json.loads((published / "results.json").read_text())
        assert [(r["variant"], r["session"]) for r in res["summary"]] == [
            ("real", "6"), ("real", "7"), ("real+twin", "6"), ("real+twin", "7")]
        assert list(res["meta"]["sessions"]) == ["6", "7"]
    # sessions in the order they ran, not as strings sort
    assert sorted(["10", "9b", "6", "11a", "9"], key=rec.session_key) == ["6", "9", "9b", "10", "11a"]
    old = {(r["variant"], r["multiple"]): r for r in before["summary"]}
    for r in res["summary"]:  # the old rows unchanged, the new ones the new stops' statistics
        if r["session"] == "6":
            assert {k: v for k, v in r.items() if k != "session"} == pytest.approx(
                old[(r["variant"], r["multiple"])], nan_ok=True)
    (p7,) = [p for p in res["paired"] if p["session"] == "7" and p["metric"] == "best_median_translation_m"]
    assert p7["change_per_seed"] == pytest.approx([0.20 - 0.40, 0.25 - 0.30])  # paired within session 7 only
    curve = rec._read_csv(published / "curve.csv")  # in table order; rows without a variant are real only
    assert [(rec.variant_of(r), r["session"], r["seed"]) for r in curve] == [
        (v, s, k) for v in ("real", "real+twin") for s in (6, 7) for k in (0, 1)]
    md = (published / "results.md").read_text()
    assert "| seeds | session |" in md and "| 0,1 | 7 |" in md and "(session 7)" in md
