"""A small study end to end with `--seeds 2` and the `stereo` condition (a second camera is
rendered by simloc in a child process): every (model, condition, seed) cell is trained and
evaluated, seeds differ, the stereo dataset has the source's poses, and `external`, whose
depth source a condition cannot carry, is refused before anything is made."""

import csv
import warnings

import numpy as np
import pytest

from fusionloc.commands.cli import main
from simloc.commands.cli import main as simloc_main
from tests.study.test_study import TINY


@pytest.fixture(scope="module")
def walks(tmp_path_factory):
    """Three walks of 12 frames at 160x120, ideal: the stereo condition renders every frame
    again through a second camera at the sensor's native 640x480, about 0.13 s a frame."""
    out = tmp_path_factory.mktemp("walks") / "room"
    assert simloc_main(["render", "--scene", "room", "--frames", "36", "--sequences", "3", "--test-sequences", "1",
                        "--width", "160", "--height", "120", "--sensor", "ideal", "--workers", "1", "--no-progress",
                        "--out", str(out)]) == 0
    return out


def test_two_seeds_and_stereo_end_to_end(walks, tmp_path):
    out = tmp_path / "study"
    args = ["study", "--data", str(walks), "--models", "pointnet_pose", "--depth", "ideal,stereo",
            "--seeds", "2", "--out", str(out), *[a for a in TINY if a != "--no-figures"]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(args) == 0
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert sorted((r["depth"], r["seed"]) for r in rows) == [("ideal", "0"), ("ideal", "1"),
                                                              ("stereo", "0"), ("stereo", "1")]
    for d in ("ideal", "stereo"):
        a, b = (float(r["median_translation_m"]) for r in rows if r["depth"] == d)
        assert a != b  # the two seeds are two trainings
    valid = {r["depth"]: float(r["valid_depth"]) for r in rows}
    assert 0 < valid["stereo"] < valid["ideal"]  # stereo loses texture-less and occluded pixels
    for r in rows:  # without --no-figures every cell's evaluation draws its three figures
        ev = out / r["run"] / "eval_test"
        assert all((ev / f).stat().st_size > 0 for f in ("error_cdf.png", "trajectory_top.png", "errors_along.png"))
    md = (out / "results.md").read_text()
    first = md.split("## median translation error (m), labels exact")[1].split("Difference")[0]
    assert first.count("(n=2)") == 2 and "±" in first  # each cell: mean ± 95 % CI over 2 seeds
    # the stereo dataset was rendered with the source's poses
    src = sorted((walks / "seq-01").glob("*.pose.txt"))
    st = sorted((out / "datasets" / "stereo" / "seq-01").glob("*.pose.txt"))
    assert len(src) == len(st) > 0
    for a, b in zip(src[::10], st[::10]):
        np.testing.assert_allclose(np.loadtxt(b), np.loadtxt(a), atol=1e-6)


def test_external_condition_is_refused_before_anything_is_made(small_dataset, tmp_path, capsys):
    out = tmp_path / "ext"
    assert main(["study", "--data", str(small_dataset), "--depth", "ideal,external", "--out", str(out),
                 *TINY]) == 2
    err = capsys.readouterr().err
    assert "depth condition 'external'" in err and "--sensor-param dir=" in err
    assert not out.exists()
