"""examples/twin_experiment.py, the real-only against real + twin experiment: the sparse pose
folders it renders from, and its statistics, table and figure (the full run is in the docs)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from fusionloc.data.testing import write_box_dataset
from simloc.format import read_pose, read_split

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def exp():
    spec = importlib.util.spec_from_file_location("twin_experiment", ROOT / "examples" / "twin_experiment.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_sparse_poses_thin_the_training_walks_and_keep_the_test_walk(exp, tmp_path):
    plan = write_box_dataset(tmp_path / "plan", 3, 1, frames=23, width=20, height=15)
    counts = exp.make_sparse_poses(plan, tmp_path / "poses", every=5)
    assert counts == {1: 5, 2: 5, 3: 5, 4: 23}  # frames 0, 5, 10, 15, 20 of each training walk
    assert read_split(tmp_path / "poses" / "TestSplit.txt") == [4]
    for k, src in enumerate(range(0, 23, 5)):
        np.testing.assert_array_equal(read_pose(tmp_path / "poses" / "seq-02" / f"frame-{k:06d}.pose.txt"),
                                      read_pose(plan / "seq-02" / f"frame-{src:06d}.pose.txt"))
    assert len(list((tmp_path / "poses" / "seq-04").glob("*.pose.txt"))) == 23
    assert not (tmp_path / "poses.tmp").exists()


def _rows(factor):
    rows = []
    for model, base in (("fusionloc", 0.3), ("pointnet_pose", 0.5)):
        for s in range(3):
            real = base + 0.05 * s
            for arm, t in (("real", real), ("real+twin", real * factor)):
                rows.append({"model": model, "train": arm, "seed": s,
                             "best_median_translation_m": t, "best_median_rotation_deg": 10.0 + s,
                             "last_median_translation_m": t + 0.01, "last_median_rotation_deg": 10.0 + s})
    return rows


def test_change_is_paired_by_seed_and_bold_only_beyond_its_interval(exp, tmp_path):
    rows = _rows(0.7)  # real + twin exactly 30 % lower on every seed
    summary = exp.summarise(rows, ["fusionloc", "pointnet_pose"])
    best = {r["model"]: r for r in summary if r["checkpoint"] == "best"}
    assert best["fusionloc"]["change_median_translation_m"] == pytest.approx(-0.3)
    assert best["fusionloc"]["change_median_translation_m_ci95"] == pytest.approx(0.0, abs=1e-12)
    assert best["fusionloc"]["real_median_translation_m"] == pytest.approx(0.35)
    assert best["fusionloc"]["seeds"] == 3
    assert best["pointnet_pose"]["change_median_rotation_deg"] == pytest.approx(0.0)
    args = type("A", (), {"seeds": 3})()
    md = exp.results_md(summary, args)
    assert "| fusionloc | best.pt | 0.350 ± 0.124 | 0.245 ± 0.087 | **-30 % ± 0** |" in md
    assert "| pointnet_pose | best.pt | 10.00 ± 0.00" not in md  # rotations differ by seed
    assert "+0 % ± 0 |" in md and "**+0 %" not in md  # no change is not bold
    exp.plot(rows, ["fusionloc", "pointnet_pose"], tmp_path / "r.png")
    assert (tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG"
