"""examples/real_recording.py --variants on a tiny box recording and its "views" (another box
render in the recording's world frame): every variant takes the same number of optimisation steps
(counted by Adam in the checkpoints), twin only never reads a real training frame other than the
held-out validation blocks, twin-then-real starts from the twin run's checkpoint, a rerun trains
nothing, the paired table is the seeds' differences, and bad input ends in one line, exit 2."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusionloc.data import reader as reader_module
from fusionloc.data.poses import PoseNormalization
from fusionloc.data.reader import SevenScenesReader
from fusionloc.data.testing import write_box_dataset
from fusionloc.evaluation import evaluate as evaluate_module
from fusionloc.experiments import real_variants as rv
from fusionloc.experiments.study_results import mean_ci
from fusionloc.models.checkpoint import load_checkpoint
from fusionloc.training.splits import validation_split

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.usefixtures("quiet")  # tests/fusionloc/conftest.py


@pytest.fixture(scope="module")
def rec():
    spec = importlib.util.spec_from_file_location("real_recording", ROOT / "examples" / "real_recording.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses resolve their annotations through it
    spec.loader.exec_module(mod)
    return mod


def _views(root: Path, frames: int, world_frame: str, seed: int = 4) -> Path:
    views = write_box_dataset(root, 1, 0, frames=frames, seed=seed)
    (views / "manifest.json").write_text(json.dumps({"scene": "twin", "world_frame": world_frame}))
    return views


def _adam_steps(ckpt: Path) -> int:
    """Optimisation steps a checkpoint's Adam has taken (its per-parameter step counter)."""
    state = load_checkpoint(ckpt)["optimizer"]["state"]
    steps = {int(float(s["step"])) for s in state.values()}
    assert len(steps) == 1
    return steps.pop()


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    """A recording whose split leaves 56 real training frames (2 plain / 4 mixed steps per epoch
    at 15/32 views, asserted below) and 96 views (3 steps per epoch): 12 steps are whole epochs
    of each, and so are 6."""
    tmp = tmp_path_factory.mktemp("variants")
    data = write_box_dataset(tmp / "box", 1, 1, frames=84, seed=3)
    for f in (data / "seq-02").iterdir():  # 8 test frames are enough to evaluate on, and quick
        if int(f.name.split(".")[0].split("-")[1]) >= 8:
            f.unlink()
    for f in (data / "seq-01").glob("*.color.png"):  # colour as JPEG files, as in the real recording
        cv2.imwrite(str(f.with_name(f.name.replace(".png", ".jpg"))), cv2.imread(str(f)))
        f.unlink()
    views = _views(tmp / "views", 96, "folder:box")
    return data, views


def test_every_variant_takes_the_same_steps_and_twin_only_reads_no_real_training_frame(rec, box, tmp_path,
                                                                                     monkeypatch):
    data, views = box
    real = SevenScenesReader(data, "train")
    tr, va, _ = validation_split(real, "heldout", 0.1, None, None)
    assert rv.plain_steps_per_epoch(len(tr), 32) == 2 and rv.mixed_steps_per_epoch(len(tr), 96, 32, 15 / 32) == 4
    real_train = {str(real.frames[i].stem.resolve()) for i in tr}
    real_val = {str(real.frames[i].stem.resolve()) for i in va}
    # which frames each training run reads, by run folder (the reader's depth loader, in-process:
    # PointNet-Pose reads depth only)
    runs, reads = [], {}
    orig_read_depth, orig_train = reader_module.read_depth_png, rec.train

    def read_depth(path, *a, **k):
        if runs:
            reads.setdefault(runs[-1], set()).add(str(Path(path).resolve()).rsplit(".depth.png", 1)[0])
        return orig_read_depth(path, *a, **k)

    def train(cfg):
        runs.append(cfg.out)
        try:
            return orig_train(cfg)
        finally:
            runs.pop()

    monkeypatch.setattr(reader_module, "read_depth_png", read_depth)
    monkeypatch.setattr(rec, "train", train)
    for name in ("plot_error_cdf", "plot_trajectories", "plot_errors_along"):  # figures: not what is tested here
        monkeypatch.setattr(evaluate_module, name, lambda *a, **k: None)
    monkeypatch.setattr(rec, "plot_results", lambda *a, **k: None)
    monkeypatch.setattr(rec, "plot_curve", lambda *a, **k: None)
    out = tmp_path / "run"
    budget = f"{12 / rec.demo_steps():.12g}"
    argv = ["--data", str(data), "--out", str(out), "--models", "pointnet_pose", "--seeds", "0",
            "--variants", "real,real+twin,twin,twin-then-real", "--views", str(views), "--budgets", budget,
            "--curve", budget, "--icp-budgets", "", "--order", "budget", "--no-progress"]
    assert rec.main(argv) == 0
    rows = {(r["variant"], r["multiple"]): r for r in json.loads((out / "curve.json").read_text())["rows"]}
    for variant in rv.VARIANTS:  # the same 12 steps, as the checkpoints' Adam counted them
        r = rows[(variant, float(budget))]
        stop = Path(r["run"])
        assert r["steps"] == 12, variant
        if variant == "twin-then-real":
            first = Path(r["init"])
            assert r["steps_before"] == 6 and first.parent == Path(rows[("twin", float(budget) / 2)]["run"])
            assert _adam_steps(first) == 6 and _adam_steps(stop / "last.pt") == 6
            assert json.loads((stop.parent / "config.json").read_text())["init"] == str(first)
        else:
            assert _adam_steps(stop / "last.pt") == 12, variant
    twin_run = str(Path(rows[("twin", float(budget))]["run"]).parent)
    twin_reads = set().union(*(v for k, v in reads.items() if k == twin_run))
    assert twin_reads & real_val  # validation (best.pt) on the real held-out blocks...
    assert not twin_reads & real_train  # ...and not one real training frame
    assert twin_reads - real_val <= {str(f.stem.resolve()) for f in SevenScenesReader(views, "train").frames}
    assert reads[str(Path(rows[("real+twin", float(budget))]["run"]).parent)] & real_train
    cfg = json.loads((Path(twin_run) / "config.json").read_text())  # the real training frames' normalisation
    assert PoseNormalization.from_dict(cfg["normalization"]) == PoseNormalization.fit(real.subset(tr).poses[:, :3, 3])
    assert cfg["train_frames"] == 96 and cfg["val_frames"] == len(va)
    # selected on the real validation blocks (the link folder's test split), not on the reported test
    assert cfg["test_split_is_validation"] is True and cfg["model_selection_on_test"] is False
    assert cfg["validation"]["test_split_is_validation"] is True  # and config.json's description says so
    assert "not the frames the run is reported on" in cfg["validation"]["description"]
    m = json.loads((Path(rows[("twin", float(budget))]["run"]) / "eval_test" / "metrics.json").read_text())
    assert m["model_selection_on_test"] is False
    for r in rows.values():  # every variant is tested on the recording's own test split
        m = json.loads((Path(r["run"]) / "eval_test" / "metrics.json").read_text())
        assert Path(m["dataset"]["path"]) == data.resolve() and m["split"] == "test"
    md = (out / "results.md").read_text()
    assert "| twin-then-real | pointnet_pose |" in md and "12 = 6 twin + 6 real" in md
    # a rerun: every stop is finished, nothing trains and no checkpoint changes
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.pt")}
    calls = []
    monkeypatch.setattr(rec, "train", lambda cfg: calls.append(cfg))
    assert rec.main(argv) == 0
    assert calls == [] and {p: p.stat().st_mtime_ns for p in out.rglob("*.pt")} == stamps


def test_twin_only_data_links_the_views_and_the_validation_blocks_only(box, tmp_path):
    data, views = box
    real = SevenScenesReader(data, "train")
    _, va, _ = validation_split(real, "heldout", 0.1, None, None)
    out = rv.write_twin_data(data, views, tmp_path / "twin-only", va)
    train, test = SevenScenesReader(out, "train"), SevenScenesReader(out, "test")
    want_train = [f.stem.resolve() for f in SevenScenesReader(views, "train").frames]
    assert [Path(f"{f.stem}.color.png").resolve() for f in train.frames] == \
        [Path(f"{s}.color.png") for s in want_train]
    assert [Path(f"{f.stem}.depth.png").resolve() for f in test.frames] == \
        [Path(f"{real.frames[i].stem}.depth.png").resolve() for i in va]
    np.testing.assert_array_equal(test.poses, real.poses[va])
    assert rv.write_twin_data(data, views, tmp_path / "twin-only", va) == out  # kept as is


def test_paired_changes_are_the_seeds_differences(rec):
    rows = [{"variant": v, "model": "m", "seed": s, "multiple": 1.0, "steps": 540,
             "best_median_translation_m": x, "best_within_25cm_25deg": 0.1 * s}
            for v, xs in (("real", (0.40, 0.30, 0.50)), ("real+twin", (0.20, 0.25, 0.30))) for s, x in enumerate(xs)]
    (p,) = [p for p in rec.paired(rows, [1.0]) if p["metric"] == "best_median_translation_m"]
    d = [0.20 - 0.40, 0.25 - 0.30, 0.30 - 0.50]
    m, h, n = mean_ci(d)
    assert p["change_per_seed"] == pytest.approx(d) and (p["change"], p["change_ci95"], p["n"]) == (m, h, 3)
    rm, rh, _ = mean_ci([a / b for a, b in zip(d, (0.40, 0.30, 0.50))])
    assert (p["relative"], p["relative_ci95"]) == pytest.approx((rm, rh))
    assert p["verdict"] == ("lower" if m + h < 0 else "no difference")
    (q,) = [p for p in rec.paired(rows, [1.0]) if p["metric"] == "best_within_25cm_25deg"]
    assert q["change_per_seed"] == [0.0, 0.0, 0.0] and q["verdict"] == "no difference"
    assert rec.verdict(-0.3, 0.1) == "lower" and rec.verdict(0.3, 0.1) == "higher" and \
        rec.verdict(-0.05, 0.1) == "no difference"


@pytest.mark.parametrize("mean, half, share, expected", [
    (0.97, 0.10, True, (0.10, 0.03)),  # a share's whisker ends at 1
    (0.04, 0.10, True, (0.04, 0.10)),  # and at 0
    (0.30, 0.50, False, (0.30, 0.50)),  # an error's at 0 only
    (0.50, 0.20, True, (0.20, 0.20)),  # inside [0, 1]: the interval as it is
])
def test_results_figure_whiskers_stay_where_the_measure_can_be(rec, mean, half, share, expected):
    (below,), (above,) = rec._whisker(mean, half, share)
    assert (below, above) == pytest.approx(expected)


@pytest.mark.parametrize("extra, match", [
    (["--variants", "twin"], "--views DIR"),
    (["--variants", "real,sim"], "unknown 'sim'"),
    (["--variants", "twin", "--views", "OTHER"], "world frame 'folder:other'"),
    (["--variants", "real+twin", "--views", "VIEWS", "--extra-ratio", "1"], "--extra-ratio 1"),
])
def test_bad_variant_input_is_one_line_and_trains_nothing(rec, box, tmp_path, capsys, monkeypatch, extra, match):
    data, views = box
    other = write_box_dataset(tmp_path / "other", 1, 0, frames=4, seed=1)
    extra = [str(other) if a == "OTHER" else str(views) if a == "VIEWS" else a for a in extra]
    monkeypatch.setattr(rec, "train", lambda cfg: pytest.fail("trained"))
    out = tmp_path / "run"
    assert rec.main(["--data", str(data), "--out", str(out), "--models", "pointnet_pose", "--seeds", "0",
                     "--icp-budgets", "", "--no-progress", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]
    assert not (out / "runs").exists()
