"""The shipped sim-* scenes (7-Scenes counterparts): splits like the real ones, valid depth over
most of every rendered view, trajectories in free space, and the traits of their real counterparts
(heads: ~0.5 m of motion; stairs: a climb). Rendering runs in a child process (tests.scenes_probe)
that never imports torch."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from simloc.format import read_split
from simloc.render.job import plan_sequences
from simloc.render.sim7 import REAL_TOTAL, SIM7, sim7_frames
from simloc.scene.library import resolve_scene
from tests.conftest import ROOT, run_main

# the official splits (train / test sequence numbers) of the real scenes (docs/format.md)
REAL_SPLITS = {
    "chess": ([1, 2, 4, 6], [3, 5]), "fire": ([1, 2], [3, 4]), "heads": ([2], [1]),
    "office": ([1, 3, 4, 5, 8, 10], [2, 6, 7, 9]), "pumpkin": ([2, 3, 6, 8], [1, 7]),
    "redkitchen": ([1, 2, 5, 7, 8, 11, 13], [3, 4, 6, 12, 14]), "stairs": ([2, 3, 5, 6], [1, 4]),
}
SIM_NAMES = [scene for _, scene, _ in SIM7]


def _probe(args: dict) -> dict:
    p = subprocess.run([sys.executable, "-m", "tests.scenes_probe", json.dumps(args)], capture_output=True,
                       text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def probe():
    """Every sim-* scene: all default sequences at full length, 6 views at 160x120."""
    return _probe({"mode": "scenes", "scenes": SIM_NAMES, "views": 6, "size": [160, 120]})


def test_seven_scenes_are_shipped_with_the_real_splits():
    for folder, scene, frames in SIM7:
        spec = resolve_scene(scene)
        train, test = REAL_SPLITS[folder]
        n = len(train) + len(test)
        assert (spec.sequences, spec.test_sequences) == (n, len(test)), scene
        assert spec.frames_per_sequence == (500 if folder == "stairs" else 1000), scene
        assert spec.sequences * spec.frames_per_sequence == frames
        # the real sequence numbers, renumbered 1..n in order, give the test ids
        real = sorted(train + test)
        assert spec.test_ids == [real.index(k) + 1 for k in test], scene
        plans = plan_sequences(frames, n, len(test), spec.test_ids)
        assert [p.seq for p in plans if p.split == "test"] == spec.test_ids
    assert REAL_TOTAL == 40 * 1000 + 6 * 500  # 7-Scenes: 40 sequences of 1000 frames, 6 (stairs) of 500


def test_every_view_has_valid_depth_over_most_of_the_image(probe):
    for name, r in probe.items():
        assert min(r["hit"]) > 0.99, (name, r["hit"])  # the room shell closes every view
        valid = np.asarray(r["valid"])  # depth inside the ideal sensor's 0.8-4 m
        assert np.median(valid) >= 0.85 and valid.min() >= 0.5, (name, valid.round(2).tolist())


def test_trajectories_stay_in_free_space(probe):
    for name, r in probe.items():
        c = r["clearance_spec"]
        assert r["inside_room"], name
        # grid clearance at every pose and between poses; exact distance to the mesh at sampled poses
        assert r["grid_clearance_min"] >= 0.5 * c, (name, r["grid_clearance_min"])
        assert r["mesh_distance_min"] >= 0.5 * c, (name, r["mesh_distance_min"])


def test_motion_like_7scenes_and_the_traits_of_each_scene(probe):
    for name, r in probe.items():
        assert 0.03 <= r["speed_median"] <= 0.5, (name, r["speed_median"])
    heads = probe["sim-heads"]["extent"]
    assert 0.3 <= max(heads) <= 0.8, heads  # a small desk area, ~0.5 m of camera motion
    assert probe["sim-heads"]["speed_median"] < probe["sim-office"]["speed_median"]
    stairs = probe["sim-stairs"]["extent"]
    assert stairs[2] >= 1.5 and stairs[1] >= 3.0, stairs  # walks up and down a 2 m staircase
    assert max(probe["sim-office"]["extent"][:2]) > max(probe["sim-chess"]["extent"][:2])


def test_sim7_frames_keep_the_real_proportions():
    f = sim7_frames(4300)
    assert f["sim-office"] == 1000 and f["sim-heads"] == 200 and f["sim-stairs"] == 300
    assert sim7_frames(None)["sim-chess"] is None
    p = run_main("render", "--scene", "sim7", "--frames", 40, "--out", "/nonexistent/sim7", check=False)
    assert p.returncode == 2 and "with --scene sim7 give --frames 79 or more" in p.stderr, p.stderr


def test_render_sim7_writes_the_real_folder_structure(tmp_path):
    out = tmp_path / "sim7"
    run_main("render", "--scene", "sim7", "--frames", 172, "--width", 64, "--height", 48, "--workers", 1,
            "--out", out, "--no-progress")
    assert sorted(p.name for p in out.iterdir()) == sorted(REAL_SPLITS)
    for folder, scene, frames in SIM7:
        d = out / folder
        train, test = REAL_SPLITS[folder]
        n = len(train) + len(test)
        assert sorted(p.name for p in d.glob("seq-*")) == [f"seq-{k:02d}" for k in range(1, n + 1)]
        assert len(read_split(d / "TestSplit.txt")) == len(test)
        assert len(read_split(d / "TrainSplit.txt")) == len(train)
        n_frames = sum(len(list(s.glob("*.pose.txt"))) for s in d.glob("seq-*"))
        assert n_frames == round(172 * frames / REAL_TOTAL)
        assert json.loads((d / "manifest.json").read_text())["scene"] == scene


def test_stairs_hide_depth_behind_their_steps():
    """Looking up the staircase from its foot, every riser hides the tread behind it: down the
    image's centre column the depth jumps forward and back again at each step edge."""
    r = _probe({"mode": "view", "scene": "sim-stairs", "eye": [1.3, 0.9, 1.45], "target": [1.3, 3.5, 1.2],
                "size": [160, 120]})
    col = np.asarray(r["depth"])[:, 80]
    assert np.all(col > 0)
    step = np.diff(col)
    jumps = np.abs(step) > 0.12  # occlusion edges, not the smooth slope of a surface
    # the steps above eye height (4 of 12 at 1.45 m) show only their risers: from one riser to the
    # next the depth jumps by the hidden tread's depth, 3.0 m / 12 = 0.25 m
    hidden_treads = (np.abs(step) > 0.2) & (np.abs(step) < 0.3)
    assert jumps.sum() >= 4 and hidden_treads.sum() >= 3, step[jumps].round(2).tolist()


def test_test_sequences_revisit_the_training_space_without_copying_it(probe):
    """A test pose should have a training pose within 0.5 m looking within 30 degrees (revisits),
    yet test paths are their own (centimetres from the nearest training position, not zero)."""
    for name, r in probe.items():
        assert r["test_covered"] >= 0.9, (name, r["test_covered"])
        assert r["test_nearest_median"] >= 0.01, (name, r["test_nearest_median"])
