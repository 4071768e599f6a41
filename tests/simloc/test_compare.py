"""`simloc compare` (a render against a recording, frames matched by pose) and the twin's default rig:
a twin renders in its recording's own camera rig, whose colour matches the recording better than a
registered camera's."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from simloc.dataset.compare import compare_frame, match_frames, psnr
from simloc.dataset.reconstruct import ReconstructConfig, reconstruct
from simloc.format import read_rig
from simloc.geometry import axis_angle_to_rotation
from tests.conftest import realdata, run_main

SIZE = ("--width", 96, "--height", 72)


@pytest.fixture(scope="module")
def seven_scenes_rig_twin(tmp_path_factory):
    """A room rendered in the 7-Scenes rig (colour f = 525 beside the depth camera), its twin, and the
    twin drawn at the recording's training poses in the default rig and in --rig registered."""
    root = tmp_path_factory.mktemp("rig")
    rec = root / "rec"
    run_main("render", "--scene", "room", "--frames", 24, "--sequences", 2, "--test-sequences", 1, *SIZE,
            "--rig", "7scenes", "--sensor", "ideal", "--out", rec, "--workers", 1, "--no-progress")
    twin = root / "twin.ply"
    reconstruct(ReconstructConfig(data=str(rec), out=str(twin), progress=False))
    out = {}
    for name, extra in (("default", ()), ("registered", ("--rig", "registered"))):
        out[name] = root / name
        run_main("render", "--scene", twin, "--trajectory", rec / "seq-01", "--sensor", "ideal", *SIZE, *extra,
                "--out", out[name], "--workers", 1, "--no-progress")
    return rec, out


def test_a_twin_renders_in_its_recordings_rig_by_default(seven_scenes_rig_twin):
    rec, out = seven_scenes_rig_twin
    mine, src = read_rig(out["default"]), read_rig(rec)
    assert mine.to_json() == src.to_json() and not mine.registered
    assert json.loads((out["default"] / "manifest.json").read_text())["rig"] == "source"
    reg = read_rig(out["registered"])
    assert reg.registered and reg.color.fx == reg.depth.fx


def test_source_rig_colour_matches_the_recording_better_than_registered(seven_scenes_rig_twin, tmp_path):
    rec, out = seven_scenes_rig_twin
    res = {}
    for name, d in out.items():
        p = run_main("compare", "--data", rec, "--render", d, "--out", tmp_path / name, "--no-progress")
        res[name] = json.loads((tmp_path / name / "compare.json").read_text())["summary"]
        assert "compared 12 frames" in p.stdout
    assert res["default"]["same_rig"] and not res["registered"]["same_rig"]
    # depth follows the depth camera in both: equal; colour lines up only in the recording's rig
    assert res["default"]["depth_error_median_m"] == res["registered"]["depth_error_median_m"]
    assert res["default"]["colour_psnr_db_median"] > res["registered"]["colour_psnr_db_median"] + 3.0


@pytest.mark.slow
def test_source_rig_wins_on_the_real_recording(tmp_path):
    """Opt-in: a twin of the real redkitchen recording (every 5th frame of seq-01), drawn at 10 seq-02
    poses: colour PSNR over covered pixels in the 7-Scenes rig beats the registered camera's."""
    data = realdata("7scenes-redkitchen-700")
    twin = tmp_path / "twin.ply"
    reconstruct(ReconstructConfig(data=str(data), out=str(twin), every=5, progress=False))
    poses = tmp_path / "poses"
    poses.mkdir()
    for k, i in enumerate(range(0, 200, 20)):
        shutil.copyfile(data / "seq-02" / f"frame-{i:06d}.pose.txt", poses / f"frame-{k:06d}.pose.txt")
    psnrs = {}
    for name, extra in (("default", ()), ("registered", ("--rig", "registered"))):
        r = tmp_path / name
        run_main("render", "--scene", twin, "--trajectory", poses, "--sensor", "ideal", *extra, "--out", r,
                "--no-progress")
        run_main("compare", "--data", data, "--render", r, "--no-figure", "--no-progress")
        psnrs[name] = json.loads((r / "compare" / "compare.json").read_text())["summary"]["colour_psnr_db_median"]
    assert psnrs["default"] > psnrs["registered"] + 0.5, psnrs


def test_a_dataset_compared_with_itself_is_exact(seven_scenes_rig_twin, tmp_path):
    rec, _ = seven_scenes_rig_twin
    for ref in ("depth", "ideal"):  # the ideal sensor: depth.png is depth.ideal.png within its range
        run_main("compare", "--data", rec, "--render", rec, "--out", tmp_path / "self", "--reference", ref,
                "--no-figure" if ref == "ideal" else "--no-progress", "--no-progress")
        s = json.loads((tmp_path / "self" / "compare.json").read_text())["summary"]
        assert s["frames"] == 24 and s["frames_unmatched"] == 0 and s["reference"] == ref
        assert s["coverage_median"] == 1.0 and s["depth_error_median_m"] == 0.0 and s["within_5cm"] == 1.0
        assert s["colour_psnr_db_median"] == float("inf") and s["same_rig"]
    for f in ("compare.csv", "compare.md", "compare.png"):
        assert (tmp_path / "self" / f).stat().st_size > 0


def _frame(rng, h=30, w=40):
    d = rng.uniform(1.0, 3.0, (h, w)).astype(np.float32)
    c = rng.integers(20, 230, (h, w, 3)).astype(np.uint8)
    return d, c


def test_frame_statistics_follow_planted_errors():
    rng = np.random.default_rng(0)
    d, c = _frame(rng)
    row, err = compare_frame(d, d + 0.03, c, c + 10)
    assert row["coverage"] == 1.0 and abs(row["depth_error_median_m"] - 0.03) < 1e-5 and row["within_5cm"] == 1.0
    assert abs(row["colour_psnr_db"] - 10 * np.log10(255**2 / 100)) < 1e-9  # MSE 100
    row, _ = compare_frame(d, d + 0.06, c, c)
    assert row["within_5cm"] == 0.0 and row["colour_psnr_db"] == float("inf")
    holes = rng.uniform(size=d.shape) < 0.1
    no_surface = rng.uniform(size=d.shape) < 0.2
    real, twin = np.where(holes, 0, d), np.where(no_surface, 0, d)
    row, err = compare_frame(real, twin, c, c)
    assert row["real_holes"] == pytest.approx(np.mean(holes[~no_surface]))
    assert row["render_holes"] == pytest.approx(np.mean(no_surface))
    assert row["coverage"] == pytest.approx(np.sum(~holes & ~no_surface) / np.sum(~holes))
    assert len(err) == np.sum(~holes & ~no_surface)


def test_psnr_ignores_uncovered_pixels():
    a = np.full((4, 4, 3), 100, np.uint8)
    b = a.copy()
    b[0] = 0  # background row, outside the mask
    mask = np.any(b > 0, axis=2)
    assert psnr(a, b, mask) == float("inf") and np.isnan(psnr(a, b, np.zeros((4, 4), bool)))


def test_frames_match_by_pose_within_tolerance():
    rng = np.random.default_rng(1)
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, 3] = rng.uniform(-2, 2, (5, 3))
    for i in range(5):
        T[i, :3, :3] = axis_angle_to_rotation(rng.normal(size=3))
    Q = T[[3, 1]].copy()
    np.testing.assert_array_equal(match_frames(Q, T, 0.005, 0.5), [3, 1])
    moved, turned = Q.copy(), Q.copy()
    moved[0, :3, 3] += [0.01, 0, 0]  # 1 cm
    turned[1, :3, :3] = axis_angle_to_rotation(np.radians([1.0, 0, 0])) @ turned[1, :3, :3]  # 1 deg
    np.testing.assert_array_equal(match_frames(moved, T, 0.005, 0.5), [-1, 1])
    np.testing.assert_array_equal(match_frames(turned, T, 0.005, 0.5), [3, -1])
    sloppy = Q.copy()
    sloppy[:, :3, :3] *= 1 - 1.5e-4  # recorded rotations are orthonormal only to about 3e-4
    np.testing.assert_array_equal(match_frames(sloppy, T, 0.005, 0.5), [3, 1])


def test_bad_comparisons_are_refused_in_one_line(seven_scenes_rig_twin, small_dataset, tmp_path):
    rec, out = seven_scenes_rig_twin
    for args, words in (
        (("--data", rec, "--render", small_dataset), "160x120"),  # another size
        (("--data", rec, "--render", tmp_path / "none"), "--render"),
        (("--data", small_dataset, "--render", small_dataset, "--pose-tol-m", "-1"), "--pose-tol-m"),
    ):
        p = run_main("compare", *args, "--no-progress", check=False)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and words in p.stderr, p.stderr
    other = tmp_path / "other"
    shutil.copytree(out["default"], other)
    for f in (other / "seq-01").glob("*.pose.txt"):  # the same frames 1 m away: no pose matches
        lines = f.read_text().splitlines()
        row = lines[0].split()
        row[3] = str(float(row[3]) + 1.0)
        f.write_text("\n".join([" ".join(row), *lines[1:]]) + "\n")
    p = run_main("compare", "--data", rec, "--render", other, "--no-progress", check=False)
    assert p.returncode == 2 and "none of its 12 poses matches" in p.stderr and not (other / "compare").exists()
