"""The kinect_v1 depth effects measured on the model's output, each against its published figure
or its parameter: the lateral shift (Nguyen et al.'s 0.8 px at theta = 0), the angle term of the
axial noise, the 6-px correlation of the noise, `edge_ragged_prob`, and min_depth/max_depth in
the depth files that `simloc degrade` writes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from simloc.format import read_depth_png
from simloc.sensors.kinect_v1 import DEPTH_EFFECTS, KinectV1Params, nguyen_axial_sigma, simulate
from simloc.sensors.synthetic import K_KINECT, box_on_wall, tilted_plane, wall
from tests.conftest import run_main


def only(*effects, **params) -> KinectV1Params:
    return KinectV1Params(off=tuple(e for e in DEPTH_EFFECTS if e not in effects), **params)


def rng(seed=0):
    return np.random.default_rng(seed)


def step_edge() -> np.ndarray:
    d = np.full((480, 640), 2.0, np.float32)
    d[:, :320] = 1.0
    return d


def edge_positions(out: np.ndarray) -> np.ndarray:
    """Per row, how many pixels show the near side of the vertical step edge at column 320."""
    return np.isclose(out, 1.0).sum(axis=1)[20:-20]


def test_lateral_shift_makes_edges_ragged_by_the_published_sigma():
    d = step_edge()
    out1 = simulate(d, K_KINECT, only("lateral"), rng())
    out2 = simulate(d, K_KINECT, only("lateral", noise_scale=2.0), rng())
    assert set(np.unique(out1)) == {1.0, 2.0}  # nearest-neighbour resampling: no new depths
    s1, s2 = edge_positions(out1).std(), edge_positions(out2).std()
    assert 0.6 <= s1 <= 1.0, s1  # sigma_L = 0.8 px at theta = 0 (Nguyen et al. 2012)
    assert 1.5 <= s2 / s1 <= 2.3, (s1, s2)  # scales with noise_scale (rounding to pixels damps it)
    assert edge_positions(simulate(d, K_KINECT, only(), rng())).std() == 0
    assert abs(edge_positions(out1).mean() - 320) < 0.5  # a shift, not a bias (sd of this mean ~0.12 px)


@pytest.mark.parametrize("angle", [0, 60, 75])
def test_axial_noise_follows_nguyen_with_its_angle_term(angle):
    t = tilted_plane(2.0, angle)
    out = simulate(t, K_KINECT, only("noise"), rng())
    band = (np.abs(t - 2.0) < 0.1) & (out > 0)
    measured = float((out - t)[band].std())
    expected = nguyen_axial_sigma(2.0, np.radians(angle))
    assert abs(measured / expected - 1) < 0.08, (measured, expected)


def test_the_angle_term_is_there():
    flat, steep = (float((simulate(t, K_KINECT, only("noise"), rng()) - t)[np.abs(t - 2.0) < 0.1].std())
                   for t in (tilted_plane(2.0, 0), tilted_plane(2.0, 75)))
    # 0.0001 / sqrt(z) theta^2 / (pi/2 - theta)^2 adds 29 % at 75 degrees and 2 m
    assert steep / flat > 1.2, (flat, steep)


def _half_width(r: np.ndarray) -> float:
    """Lag (px, interpolated) at which the horizontal autocorrelation of r falls to 0.5."""
    r = r - r.mean()
    ac = [1.0] + [float(np.mean(r[:, :-k] * r[:, k:]) / r.var()) for k in range(1, 16)]
    k = next(i for i, a in enumerate(ac) if a < 0.5)
    return k - 1 + (ac[k - 1] - 0.5) / (ac[k - 1] - ac[k])


def test_noise_is_correlated_over_noise_cell_px():
    w = wall(2.0)
    r6 = (simulate(w, K_KINECT, only("noise"), rng()) - w)[40:-40, 40:-40]
    r3 = (simulate(w, K_KINECT, only("noise", noise_cell_px=3), rng()) - w)[40:-40, 40:-40]
    h6, h3 = _half_width(r6), _half_width(r3)
    assert 3.5 <= h6 <= 5.5, h6  # a 6-px cell: correlated over ~ 4-5 px either way
    assert 1.6 <= h6 / h3 <= 2.4, (h6, h3)  # and the length follows the parameter
    r = r6 - r6.mean()
    assert abs(np.mean(r[:, :-12] * r[:, 12:]) / r.var()) < 0.05  # independent two cells apart


@pytest.mark.parametrize("prob", [0.2, 0.5])
def test_edge_ragged_prob_is_the_share_of_edge_neighbours_lost(prob):
    b = box_on_wall(1.0, 2.5)
    holes0 = simulate(b, K_KINECT, only("edges", edge_ragged_prob=0.0), rng()) == 0
    holes = simulate(b, K_KINECT, only("edges", edge_ragged_prob=prob), rng(3)) == 0
    ring = cv2.dilate(holes0.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool) & ~holes0
    assert holes0.sum() > 0 and ring.sum() > 500
    assert abs((holes & ring).sum() / ring.sum() - prob) < 0.04
    assert not (holes & ~holes0 & ~ring).any() and not (holes0 & ~holes).any()  # only next to edges
    quiet = simulate(b, K_KINECT, only("edges", edge_ragged_prob=prob, noise_scale=0.0), rng(3)) == 0
    np.testing.assert_array_equal(quiet, holes0)  # scaled by noise_scale


def test_min_and_max_depth_bound_the_written_depth(small_dataset, tmp_path):
    out = tmp_path / "deg"
    run_main("degrade", "--in", small_dataset, "--out", out, "--sensor", "kinect_v1", "--workers", 1,
            "--sensor-param", "min_depth=1.3", "--sensor-param", "max_depth=2.2")
    inside = kept = 0
    for p in sorted((out / "seq-01").glob("*.depth.png"))[::8]:
        d = read_depth_png(p)
        ideal = read_depth_png(p.with_name(p.name.replace(".depth.png", ".depth.ideal.png")))
        v = d[d > 0]
        assert v.size and v.min() >= 1.3 - 1e-3 and v.max() <= 2.2 + 1e-3, (v.min(), v.max())
        well_inside = (ideal > 1.45) & (ideal < 2.05)
        inside += int(well_inside.sum())
        kept += int((well_inside & (d > 0)).sum())
    assert inside > 1000 and kept / inside > 0.8  # in range, most pixels stay
