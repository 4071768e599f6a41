"""kinect_v1's appearance hole term (issue 19 §1): a probit model of per-pixel features realised in
blobs. Off by default (the same bytes and random stream), on it makes holes at the rates its
coefficients say, the fit recovers a planted dependence on colour, and the render and degrade
pipelines hand it the colour of the depth camera's view."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.special import ndtr, ndtri

import simloc.sensors.fit as fit
from simloc.commands.cli import main
from simloc.errors import ParameterError
from simloc.format import CameraRig, PinholeIntrinsics, write_camera_json
from simloc.sensors.base import FrameContext, get_sensor
from simloc.sensors.fit import Frame, fit_appearance, simulate_mm
from simloc.sensors.hole_model import HOLE_FEATURES, fit_probit, hole_features
from simloc.sensors.kinect_v1 import DEPTH_EFFECTS, KinectV1Params, shadow_mask, simulate
from simloc.sensors.synthetic import K_KINECT, room_view, wall
from tests.simloc.test_degrade import depth_bytes, make_dataset

ONLY_APPEARANCE = tuple(e for e in DEPTH_EFFECTS if e != "appearance")


def halves_rgb(h: int = 480, w: int = 640) -> np.ndarray:
    """Black left half (dark = 1), white right half (dark = 0)."""
    rgb = np.full((h, w, 3), 255, np.uint8)
    rgb[:, : w // 2] = 0
    return rgb


def patches_rgb(seed: int, h: int = 480, w: int = 640, cell: int = 40) -> np.ndarray:
    """Grey patches of random brightness (cell x cell px)."""
    g = np.random.default_rng(seed).integers(0, 256, (-(-h // cell), -(-w // cell)), dtype=np.uint8)
    grey = np.repeat(np.repeat(g, cell, 0), cell, 1)[:h, :w]
    return np.repeat(grey[..., None], 3, axis=2)


def test_switched_off_term_leaves_the_output_and_the_random_stream_alone():
    z, rgb = room_view(), patches_rgb(0)
    on = dict(hole_features=("dark", "depth"), hole_coef=(-1.0, 1.0, 0.2))
    cases = [(KinectV1Params(), None), (KinectV1Params(hole_noise=0.3, hole_cell_px=3), rgb),
             (KinectV1Params(off=("appearance",), **on), rgb)]
    for params, colour in cases:
        rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
        a = simulate(z, K_KINECT, KinectV1Params(), rng_a)
        b = simulate(z, K_KINECT, params, rng_b, rgb=colour)
        assert a.tobytes() == b.tobytes()
        assert rng_a.bytes(8) == rng_b.bytes(8)
    # and switched on it does change the holes
    c = simulate(z, K_KINECT, KinectV1Params(**on), np.random.default_rng(4), rgb=rgb)
    assert (c == 0).sum() > (a == 0).sum()


@pytest.mark.parametrize("c0, c1", [(-1.5, 1.0), (-0.8, -0.6)])
def test_hole_rate_follows_the_probit_on_dark_and_bright_surfaces(c0, c1):
    p = KinectV1Params(off=ONLY_APPEARANCE, hole_features=("dark",), hole_coef=(c0, c1), hole_cell_px=8)
    z, rgb = wall(2.0), halves_rgb()
    masks = [simulate(z, K_KINECT, p, np.random.default_rng(i), rgb=rgb) == 0 for i in range(12)]
    left = np.mean([m[:, :320].mean() for m in masks])
    right = np.mean([m[:, 320:].mean() for m in masks])
    assert left == pytest.approx(ndtr(c0 + c1), abs=0.02)
    assert right == pytest.approx(ndtr(c0), abs=0.02)
    # blobs: a hole's right neighbour is a hole far more often than the rate alone would give
    m = masks[0][:, 320:]
    assert (m[:, 1:] & m[:, :-1]).sum() / m[:, :-1].sum() > 2 * ndtr(c0)


def test_no_noise_makes_the_holes_follow_the_index_exactly():
    p = KinectV1Params(off=ONLY_APPEARANCE, hole_features=("dark",), hole_coef=(-0.5, 1.0), hole_noise=0.0)
    rng = np.random.default_rng(0)
    d = simulate(wall(2.0), K_KINECT, p, rng, rgb=halves_rgb())
    assert (d[:, :320] == 0).all() and (d[:, 320:] > 0).all()
    assert rng.bytes(8) == np.random.default_rng(0).bytes(8)  # deterministic: no draw


def test_every_feature_is_finite_and_in_its_range():
    z, rgb = room_view(), patches_rgb(1)
    cos_t = np.clip(np.random.default_rng(0).random(z.shape).astype(np.float32), 0, 1)
    surface = np.random.default_rng(1).random(z.shape).astype(np.float32)
    f = hole_features(z, rgb, cos_t, HOLE_FEATURES, surface, shadow_mask(z, 585.0, 0.075))
    assert f.shape == (len(HOLE_FEATURES),) + z.shape and np.isfinite(f).all()
    by = dict(zip(HOLE_FEATURES, f))
    assert np.abs(by["surface"]).max() <= 3.0 and np.allclose(ndtr(by["surface"])[np.abs(by["surface"]) < 2.9],
                                                               surface[np.abs(by["surface"]) < 2.9], atol=1e-4)
    for name in ("dark", "saturation", "edge", "grazing", "unobserved", "shadow"):
        assert by[name].min() >= 0 and by[name].max() <= 1, name
    assert by["edge"].max() == pytest.approx(1.0) and by["edge"].min() < 0.01  # the room has edges
    assert np.allclose(by["dark"], 1 - rgb[..., 0] / 255.0, atol=1e-5)  # grey: luma = the channel
    assert by["saturation"].max() == 0.0  # grey has none
    assert 0 < by["shadow"].mean() < 0.2 and set(np.unique(by["shadow"])) == {0.0, 1.0}


def test_probit_fit_recovers_planted_coefficients():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(200_000, 3))
    b = np.array([-1.2, 0.8, 0.0, -0.5])
    y = b[0] + X @ b[1:] + rng.normal(size=X.shape[0]) > 0
    got = fit_probit(X, y)
    assert np.allclose(got, b, atol=0.03), got


def ramp_rgb(seed: int, h: int = 480, w: int = 640) -> np.ndarray:
    """Grey rising smoothly along a diagonal (every level of 0-255 on a thin band), shifted by seed."""
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    grey = ((u + v + 97 * seed) % (w + h) * (255 / (w + h))).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def _colour_frames(truth: KinectV1Params, n: int, first_seed: int, colour=patches_rgb) -> list[Frame]:
    frames = []
    for k in range(n):
        ref = (room_view() * np.float32(0.6 + 0.1 * k)).astype(np.float32)
        rgb = colour(first_seed + k)
        f = Frame(ref, ref, K_KINECT, key=first_seed + k, rgb=rgb)
        frames.append(Frame(ref, simulate_mm(f, truth, seed=5, draw=7), K_KINECT, key=first_seed + k, rgb=rgb))
    return frames


def _hole_iou_and_rate(frames: list[Frame], params: KinectV1Params) -> tuple[float, float]:
    ious, holes = [], 0
    for f in frames:
        a, b = simulate_mm(f, params, seed=3) == 0, f.depth == 0
        ious.append((a & b).sum() / (a | b).sum())
        holes += int(a.sum())
    return float(np.mean(ious)), holes / sum(f.depth.size for f in frames)


def test_fit_recovers_a_planted_dependence_on_colour():
    truth = KinectV1Params(hole_features=("dark",), hole_coef=(-2.0, 1.5), hole_noise=1.0)
    frames = _colour_frames(truth, 3, 0)
    names = ("dark", "depth", "saturation")
    fitted, notes = fit_appearance(frames, KinectV1Params(), seed=0, names=names, log=lambda *_: None)
    slope = dict(zip(names, notes["probit_coef"][1:]))
    assert slope["dark"] == pytest.approx(1.5, rel=0.15), slope
    assert abs(slope["depth"]) < 0.15 and abs(slope["saturation"]) < 0.15, slope
    assert fitted.hole_features == names and len(fitted.hole_coef) == 4
    # held-out frames: the fitted term's holes overlap the truth's better than the same rate of
    # holes that ignore colour (the term with its colour slope removed, intercept matched)
    held = _colour_frames(truth, 2, 10)
    same_rate = float(ndtri(np.mean(ndtr(-2.0 + 1.5 * np.linspace(0.0, 1.0, 1001)))))  # dark is uniform
    blind = KinectV1Params(hole_features=("depth",), hole_coef=(same_rate, 0.0), hole_noise=1.0)

    assert _hole_iou_and_rate(held, fitted)[0] > _hole_iou_and_rate(held, blind)[0] + 0.05


def test_the_intercept_may_add_a_little_hole_rate_for_overlap_and_no_more(monkeypatch):
    """The fit's intercept takes the largest hole-mask IoU on the fit frames at a hole rate from the
    real one up to APPEARANCE_RATE_SLACK above it (holes that are only likely overlap best with a
    few more holes than the real rate). Real holes P = Phi(-3 + 4 dark), dark rising smoothly over
    each view so that the rate moves smoothly with the intercept: the slack's fit overlaps the fit
    frames at least as well as the exact rate's, stays within the slack of the real rate, and on
    other frames overlaps as well as the exact rate's at no more than the slack above it."""
    truth = KinectV1Params(hole_features=("dark",), hole_coef=(-3.0, 4.0), hole_noise=1.0)
    frames, held = _colour_frames(truth, 3, 0, ramp_rgb), _colour_frames(truth, 2, 10, ramp_rgb)
    quiet = dict(names=("dark",), log=lambda *_: None)
    slack, notes = fit_appearance(frames, KinectV1Params(), seed=0, **quiet)
    allowed = fit.APPEARANCE_RATE_SLACK
    assert allowed > 0
    monkeypatch.setattr(fit, "APPEARANCE_RATE_SLACK", 0.0)
    exact, notes0 = fit_appearance(frames, KinectV1Params(), seed=0, **quiet)
    target = notes["real_hole_rate_fit_frames"]
    assert notes0["hole_rate_fit_frames"] == pytest.approx(target, abs=0.005)
    assert target - 0.005 <= notes["hole_rate_fit_frames"] <= target + allowed
    assert notes["iou_fit_frames"] >= notes0["iou_fit_frames"]
    assert max(t[0] for t in notes["trials"]) == notes["iou_fit_frames"]
    (iou_slack, rate_slack), (iou_exact, rate_exact) = _hole_iou_and_rate(held, slack), _hole_iou_and_rate(held, exact)
    assert iou_slack > iou_exact - 0.005, (iou_slack, iou_exact)
    assert rate_slack - rate_exact < allowed + 0.005, (rate_slack, rate_exact)


def test_bad_appearance_values_are_refused():
    for kwargs, words in [
        (dict(hole_features=("dark",), hole_coef=(1.0,)), "needs 2 numbers"),
        (dict(hole_features=("shiny",), hole_coef=(1.0, 1.0)), "distinct names"),
        (dict(hole_features=("dark", "dark"), hole_coef=(1.0, 1.0, 1.0)), "distinct names"),
        (dict(hole_features=("dark",)), "without hole_coef"),
        (dict(hole_features=("dark",), hole_coef=(1.0, float("nan"))), "finite"),
        (dict(hole_noise=1.5), "hole_noise"),
        (dict(hole_cell_px=0), "hole_cell_px"),
    ]:
        with pytest.raises(ParameterError, match=words):
            KinectV1Params(**kwargs)


def test_sensor_without_the_view_colour_says_so():
    s = get_sensor("kinect_v1", hole_features=["dark"], hole_coef=[-1.0, 1.0])
    with pytest.raises(ParameterError, match="appearance"):
        s.depth(wall(2.0), FrameContext(K_depth=K_KINECT), np.random.default_rng(0))
    # depth features alone need no colour
    s = get_sensor("kinect_v1", hole_features=["depth"], hole_coef=[-1.0, 1.0])
    assert s.depth(wall(2.0), FrameContext(K_depth=K_KINECT), np.random.default_rng(0)).shape == (480, 640)


TERM = ["--sensor-param", 'hole_features=["dark","depth"]', "--sensor-param", "hole_coef=[-1.0,1.2,0.3]"]


def test_render_hands_the_term_the_colour_of_the_depth_view(tmp_path):
    args = ["render", "--scene", "room", "--frames", "2", "--sequences", "2", "--test-sequences", "1",
            "--width", "80", "--height", "60", "--no-progress", "--workers", "1"]
    assert main([*args, "--out", str(tmp_path / "a"), *TERM]) == 0
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    assert main([*args, "--out", str(tmp_path / "c"), "--rig", "7scenes", *TERM]) == 0  # colour rendered again
    a, b, c = ([p.read_bytes() for p in sorted((tmp_path / n).glob("seq-*/*.depth.png"))] for n in "abc")
    assert len(a) == len(b) == len(c) == 2
    assert a != b and c != b
    params = json.loads((tmp_path / "a" / "manifest.json").read_text())["sensor"]["params"]
    assert params["hole_features"] == ["dark", "depth"] and params["hole_coef"] == [-1.0, 1.2, 0.3]


def test_degrade_reads_the_colour_of_a_registered_dataset(tmp_path):
    src = make_dataset(tmp_path / "in", seqs=(1,), frames=2)
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "a"), "--workers", "1", *TERM]) == 0
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "b"), "--workers", "1"]) == 0
    assert depth_bytes(tmp_path / "a", seqs=(1,), frames=2) != depth_bytes(tmp_path / "b", seqs=(1,), frames=2)


def test_degrade_refuses_the_colour_term_on_an_unregistered_dataset(tmp_path, capsys):
    src = make_dataset(tmp_path / "in", seqs=(1,), frames=2)
    K = PinholeIntrinsics(146.25, 146.25, 80.0, 60.0)
    write_camera_json(src / "camera.json", CameraRig(width=160, height=120, depth=K, color=K, registered=False))
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "a"), "--workers", "1", *TERM]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "camera.json" in err[0] and "off=appearance" in err[0]
    assert not (tmp_path / "a").exists()
