"""`simloc calibrate --recording` (issue 19 §1): the residual statistics measure what they name, the
fit recovers the parameters of a simulated sensor, and the command runs end to end on a rendered
recording (slow) and on the real one (opt-in, SIMLOC_REALDATA)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from simloc.commands.cli import main
from simloc.sensors.fit import (
    BIN_CENTRES,
    Frame,
    _fit_distortion,
    accumulate,
    fit_kinect_v1,
    keep_dropout,
    measure,
    simulate_mm,
)
from simloc.sensors.kinect_v1 import KinectV1Params, with_effects_off
from simloc.sensors.profile import read_profile
from simloc.sensors.residual import (
    VARIOGRAM_LAGS,
    Accumulator,
    fit_variogram,
    frame_masks,
    goal_intervals,
    robust_sd,
    semivariogram,
    shadow_sides,
)
from simloc.sensors.synthetic import K_KINECT, box_on_wall, room_view
from tests.conftest import realdata


def test_robust_sd_of_a_gaussian_ignores_outliers():
    x = np.random.default_rng(0).normal(0.0, 2.0, 100_000)
    x[:2000] = 50.0
    assert robust_sd(x) == pytest.approx(2.0, rel=0.05)
    assert np.std(x) > 3.0


def test_variogram_separates_white_noise_from_a_correlated_field():
    rng = np.random.default_rng(1)
    from simloc.sensors.kinect_v1 import distortion_field

    field = distortion_field((240, 320), KinectV1Params(distortion_sd=1.0, distortion_length_px=20.0), rng)
    e = field + rng.normal(0.0, 0.5, field.shape)
    fit = fit_variogram(VARIOGRAM_LAGS, semivariogram(e))
    assert fit["nugget_sd"] == pytest.approx(0.5, rel=0.2)
    assert fit["sill_sd"] == pytest.approx(1.0, rel=0.25)
    assert fit["length_px"] == pytest.approx(20.0, rel=0.25)


def test_shadow_side_is_left_of_a_foreground_box():
    z = box_on_wall(1.0, 3.0, box=(100, 200, 200, 300), h=300, w=400)
    shadow, lit = shadow_sides(z)
    rows = slice(120, 180)
    assert shadow[rows, 190:200].all() and not shadow[rows, 300:310].any()
    assert lit[rows, 300:310].all() and not lit[rows, 190:200].any()
    assert not shadow[rows, 220:280].any()  # the box itself is foreground


def test_identical_hole_masks_have_iou_one_and_stats_match_for_identical_depth():
    ref = room_view()
    d = simulate_mm(Frame(ref, ref, K_KINECT, 0), KinectV1Params(), seed=0)
    acc = Accumulator()
    acc.add(d, ref, frame_masks(ref, K_KINECT), holes_other=d <= 0)
    s = acc.summary()
    assert s["hole_iou"] == 1.0
    assert 0.0 < s["hole_rate"] < 0.3


def test_spread_by_incidence_angle_is_the_noise_of_the_pixels_at_that_angle():
    """Noise of 2 mm below 65 deg of incidence and 20 mm above: each angle bin reports its own
    pixels' spread, while the depth bins mix the two."""
    from simloc.sensors.kinect_v1 import incidence_cos
    from simloc.sensors.residual import ANGLE_BINS
    from simloc.sensors.synthetic import tilted_plane

    rng = np.random.default_rng(4)
    acc = Accumulator()
    for tilt in (15.0, 45.0, 72.0):
        ref = tilted_plane(1.6, tilt).astype(np.float32)
        ref[(ref < 0.5) | (ref > 3.4)] = 0.0
        grazing = np.degrees(np.arccos(np.clip(incidence_cos(ref, K_KINECT), 0.0, 1.0))) >= 65.0
        sd = np.where(grazing, 0.020, 0.002)
        depth = np.where(ref > 0, ref + rng.normal(0.0, 1.0, ref.shape) * sd, 0.0).astype(np.float32)
        acc.add(depth, ref, frame_masks(ref, K_KINECT), variogram=False)
    s = acc.summary()
    low = [i for i, (lo, _) in enumerate(ANGLE_BINS) if lo < 65]
    high = [i for i, (lo, _) in enumerate(ANGLE_BINS) if lo >= 65]
    assert all(s["pixels_angle"][i] > 5000 for i in low + high)  # every angle bin is seen
    for i in low:
        assert s["sd_mm_angle"][i] == pytest.approx(2.0, rel=0.1)
    for i in high:
        assert s["sd_mm_angle"][i] == pytest.approx(20.0, rel=0.1)
    assert sum(s["pixels_angle"]) == sum(s["pixels"])  # the pixels of the depth bins, by angle


def _frames(truth: KinectV1Params, n: int = 3) -> list[Frame]:
    """Views covering 0.6-3.4 m (the room view scaled) and boxes a few px of disparity in front of
    walls (where the edge threshold decides), measured by a sensor with `truth` (draw 7: other
    random numbers than the fit's own draws)."""
    refs = []
    for k, s in enumerate(np.linspace(0.55, 1.0, n)):
        ref = (room_view() * np.float32(s)).astype(np.float32)
        ref[ref > 3.5] = 0.0
        refs.append(ref)
        z_box, z_wall = [(1.4, 1.55), (2.0, 2.4), (1.1, 1.25)][k % 3]
        ramp = np.linspace(0.95, 1.1, 640, dtype=np.float32)[None]  # slanted: no single quantisation level
        refs.append(box_on_wall(z_box, z_wall, box=(100 + 20 * k, 380, 150, 500)) * ramp)
    frames = []
    for k, ref in enumerate(refs):
        f = Frame(ref, ref, K_KINECT, key=k)
        frames.append(Frame(ref, simulate_mm(f, truth, seed=5, draw=7), K_KINECT, key=k))
    return frames


def test_goal_intervals_resample_frames_and_cover_what_the_frames_say():
    """The frame bootstrap of the goals: a sensor measured against itself has ratio 1 and no rate
    difference in every resample; a noisier one a ratio interval above 1 that holds its pooled
    ratio; frames measured by two accumulators must be the same frames."""
    truth = KinectV1Params(noise_gain_depths=BIN_CENTRES, noise_gain=(1.0,) * 6)
    noisier = replace(truth, noise_gain=(1.6,) * 6)
    frames = _frames(truth, n=3)
    real, _ = accumulate(frames, None, seed=0, variogram=False)
    same = goal_intervals(real, {"real": real}, seed=0, n=50)["real"]
    assert same["frames"] == len(frames) and same["hole_rate_diff_points"] == [0.0, 0.0]
    for lo_hi, k in zip(same["sd_ratio"], same["frames_in_bin"]):
        assert k == 0 or lo_hi == [1.0, 1.0], (lo_hi, k)
    model, depths = accumulate(frames, noisier, seed=0, variogram=False, against=[f.depth for f in frames])
    iv = goal_intervals(real, {"noisier": model}, seed=0, n=200)["noisier"]
    pooled = model.summary()["sd_mm"]
    ref = real.summary()["sd_mm"]
    bins = [i for i, k in enumerate(iv["frames_in_bin"]) if k >= 3]
    assert bins
    for i in bins:
        lo, hi = iv["sd_ratio"][i]
        assert 1.0 < lo <= pooled[i] / ref[i] <= hi, (i, lo, pooled[i] / ref[i], hi)
    lo, hi = iv["hole_iou"]
    assert 0.0 < lo <= model.summary()["hole_iou"] <= hi <= 1.0
    with pytest.raises(ValueError, match="same frames"):
        goal_intervals(real, {"fewer": accumulate(frames[:2], truth, seed=0, variogram=False)[0]}, seed=0)


def test_dropout_fills_a_shortfall_and_is_left_out_where_it_only_costs_overlap():
    """The per-bin dropout fill is kept where the other holes fall short of the real hole rate, and
    left out where they already make the real holes (its random holes then only lower the IoU)."""
    geometric = KinectV1Params()
    fill = replace(geometric, dropout_depths=BIN_CENTRES, dropout_rate=(0.04,) * 6)
    for truth, kept in ((fill, True), (geometric, False)):
        frames = _frames(truth, n=1)
        real, _ = measure(frames, None, seed=0, variogram=False)
        keep, why = keep_dropout(frames, geometric, fill, seed=0, real_rate=real["hole_rate"])
        assert keep is kept, why
        if kept:
            assert why["rate_without"] < why["real_rate"] - 0.02, why
        else:
            assert why["rate_without"] >= why["real_rate"] and why["iou_with"] < why["iou_without"] - 0.05, why


@pytest.mark.slow
def test_fit_recovers_the_parameters_of_a_simulated_sensor():
    truth = KinectV1Params(noise_gain_depths=BIN_CENTRES, noise_gain=(1.6,) * 6, edge_jump_px=4.0,
                           edge_ragged_prob=0.0, dropout_depths=BIN_CENTRES,
                           dropout_rate=(0.0, 0.0, 0.02, 0.04, 0.06, 0.08))
    frames = _frames(truth)
    fitted, notes = fit_kinect_v1(frames, seed=0, log=lambda *_: None)
    # the edge threshold (boxes 3.0, 3.7 and 4.8 px of disparity in front of walls tell 2.5, 4 and 6
    # apart); edge_ragged_prob is not identified by the IoU (ragged holes are random either way)
    assert fitted.edge_jump_px == 4.0
    assert "shadows" not in fitted.off
    # more noise than the default where the views have enough pixels (1-3 m; the split between
    # per-pixel noise and a short correlated part is only loosely identified), and the dropout rates
    gains = np.asarray(fitted.noise_gain)[1:5]
    assert np.all(gains > 1.1) and np.all(gains < 1.9), gains
    assert np.allclose(fitted.dropout_rate[1:5], truth.dropout_rate[1:5], atol=0.02), fitted.dropout_rate
    # and on other frames (other random numbers, other views) the fitted model matches the truth
    held = _frames(truth, n=2)
    real, _ = measure(held, None, seed=1)
    sim, _ = measure(held, fitted, seed=1)
    default, _ = measure(held, KinectV1Params(), seed=1)
    ok = [i for i in range(6) if np.isfinite(real["sd_mm"][i]) and real["pixels"][i] > 20_000]
    for i in ok:
        assert sim["sd_mm"][i] == pytest.approx(real["sd_mm"][i], rel=0.15)
    assert max(abs(default["sd_mm"][i] / real["sd_mm"][i] - 1) for i in ok) > 0.3  # the default is off
    assert abs(sim["hole_rate"] - real["hole_rate"]) < 0.015


def test_fit_finds_a_correlated_distortion_where_there_is_one():
    def fitted(truth):
        frames = _frames(truth, n=1)
        real, _ = measure(frames, None, seed=0)
        model, _ = measure(frames, KinectV1Params(), seed=0)
        quiet, _ = measure(frames, with_effects_off(KinectV1Params(), "noise"), seed=0)
        return _fit_distortion(real, model, quiet)

    sd, length, noise = fitted(KinectV1Params(distortion_sd=2e-3, distortion_length_px=40.0))
    assert sd == pytest.approx(2e-3, rel=0.2) and length == pytest.approx(40.0, rel=0.25)
    assert noise == pytest.approx(1.0, abs=0.15)  # the per-pixel noise is the model's own
    sd0, _, noise0 = fitted(KinectV1Params())
    assert sd0 < 0.5e-3 and noise0 == pytest.approx(1.0, abs=0.15)


def test_calibrate_recording_refuses_bad_inputs_before_any_work(tmp_path, capsys):
    from tests.simloc.test_degrade import make_dataset

    rec = make_dataset(tmp_path / "rec", seqs=(1, 2), frames=2)
    cases = [
        (["--recording", str(tmp_path / "none"), "--out", str(tmp_path / "p.json")], "folder not found"),
        (["--recording", str(rec)], "needs --out"),
        (["--recording", str(rec), "--out", str(tmp_path / "p.txt")], "expected a .json"),
        (["--recording", str(rec), "--out", str(tmp_path / "p.json"), "--figure", str(tmp_path / "f.jpg")],
         "expected a .png"),
        (["--recording", str(rec), "--out", str(tmp_path / "p.json"), "--twin", str(tmp_path / "t.ply")],
         "--twin"),
        (["--out", str(tmp_path / "p.json")], "needs --recording"),
    ]
    for argv, words in cases:
        assert main(["calibrate", *argv]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], (argv, err)
    assert not (tmp_path / "p.json").exists()


@pytest.mark.slow
def test_calibrate_recording_end_to_end_on_a_rendered_recording(tmp_path):
    """A small render of `room` as the recording: the profile is written, readable, and usable by
    `simloc degrade`; the model measured against a render of itself (the default kinect_v1 with the
    twin's own errors) stays near the real = model line."""
    rec = tmp_path / "rec"
    assert main(["render", "--scene", "room", "--frames", "160", "--sequences", "2", "--test-sequences", "1",
                 "--width", "160", "--height", "120", "--out", str(rec), "--no-progress"]) == 0
    out = tmp_path / "cal"
    assert main(["calibrate", "--recording", str(rec), "--split", "all", "--every", "4", "--no-control",
                 "--out", str(out / "p.json"), "--table", str(out / "t.md"), "--figure", str(out / "f.png"),
                 "--no-progress"]) == 0
    name, params = read_profile(out / "p.json")
    assert name == "kinect_v1" and params["noise_gain_depths"]
    measured = json.loads((out / "p.json").read_text())["measured"]
    ratios = [x for x in measured["goals"]["default"]["sd_ratio"] if np.isfinite(x)]
    assert ratios and all(0.7 < x < 1.3 for x in ratios), ratios  # the model is the recording's sensor
    assert "| 1-1.5 |" in (out / "t.md").read_text() and (out / "f.png").stat().st_size > 10_000
    assert main(["calibrate", "--recording", str(rec), "--out", str(out / "p.json")]) == 2  # exists
    # room's two short sequences look at different walls: the test split's twin covers nothing there
    assert main(["calibrate", "--recording", str(rec), "--split", "test", "--every", "8", "--no-control",
                 "--out", str(tmp_path / "none" / "p.json"), "--no-progress"]) == 2
    assert not (tmp_path / "none").exists()


@pytest.mark.slow
def test_calibrate_recording_on_the_real_recording(tmp_path):
    """Opt-in: the real 7-Scenes recording; the calibrated model is closer to the real spread than
    the default in most depth bins on held-out frames, and its hole rate within 1.5 points."""
    rec = realdata("7scenes-redkitchen-700")
    out = tmp_path / "p.json"
    assert main(["calibrate", "--recording", str(rec), "--every", "10", "--no-control", "--out", str(out),
                 "--no-progress"]) == 0
    g = json.loads(out.read_text())["measured"]["goals"]
    closer = [abs(c - 1) < abs(d - 1) for c, d in zip(g["calibrated"]["sd_ratio"], g["default"]["sd_ratio"])
              if np.isfinite(c) and np.isfinite(d)]
    assert sum(closer) >= len(closer) - 1, g
    assert g["calibrated"]["hole_rate_ok"], g
