"""kinect_v1's calibrated terms (issue 19 §1): correlated distortion, noise gain per depth, depth
dropout. Off by default (the default output stays the same bytes); each does what it says."""

from __future__ import annotations

import numpy as np
import pytest

from simloc.errors import ParameterError
from simloc.sensors.kinect_v1 import (
    DEPTH_EFFECTS,
    KinectV1Params,
    distortion_field,
    dropout_mask,
    simulate,
)
from simloc.sensors.residual import VARIOGRAM_LAGS, fit_variogram, semivariogram
from simloc.sensors.synthetic import K_KINECT, room_view, wall

ALL_BUT_NOISE = tuple(e for e in DEPTH_EFFECTS if e not in ("noise",))


def test_switched_off_terms_leave_the_output_and_the_random_stream_alone():
    z = room_view()
    neutral = KinectV1Params(noise_gain_depths=(1.0, 3.0), noise_gain=(1.0, 1.0), distortion_sd=0.0,
                             dropout_depths=(1.0,), dropout_rate=(0.0,))
    for params in (KinectV1Params(), neutral):
        rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
        a = simulate(z, K_KINECT, KinectV1Params(), rng_a)
        b = simulate(z, K_KINECT, params, rng_b)
        assert a.tobytes() == b.tobytes()
        assert rng_a.bytes(8) == rng_b.bytes(8)  # no extra draws when a term is off


@pytest.mark.parametrize("length", [10.0, 40.0])
def test_distortion_field_has_the_asked_sd_and_correlation_length(length):
    p = KinectV1Params(distortion_sd=2e-3, distortion_length_px=length)
    fields = [distortion_field((480, 640), p, np.random.default_rng(i)) for i in range(8)]
    sd = float(np.mean([f.std() for f in fields]))
    assert sd == pytest.approx(2e-3, rel=0.12)
    g = np.median([semivariogram(f) for f in fields], axis=0)
    fit = fit_variogram(VARIOGRAM_LAGS, g)
    assert fit["length_px"] == pytest.approx(length, rel=0.15)
    assert fit["nugget_sd"] < 0.2 * fit["sill_sd"]  # smooth: no per-pixel part
    again = distortion_field((480, 640), p, np.random.default_rng(0))
    assert again.tobytes() == fields[0].tobytes()


def test_distortion_enters_in_inverse_depth():
    """On a wall at z the depth error is distortion_sd * z^2 (a disparity error)."""
    off = ALL_BUT_NOISE + ("noise",)
    off = tuple(e for e in off if e not in ("distortion",))
    for z in (1.0, 2.0, 3.0):
        p = KinectV1Params(distortion_sd=1e-3, distortion_length_px=30.0, off=off, max_depth=10.0)
        d = simulate(wall(z), K_KINECT, p, np.random.default_rng(1))
        assert float(np.std(d - z)) == pytest.approx(1e-3 * z * z, rel=0.25)


def test_noise_gain_scales_the_disparity_noise_per_depth():
    off = tuple(e for e in DEPTH_EFFECTS if e not in ("noise",))
    base = KinectV1Params(off=off, max_depth=10.0)
    gained = KinectV1Params(off=off, max_depth=10.0, noise_gain_depths=(1.0, 3.0), noise_gain=(1.0, 3.0))
    for z, gain in ((1.0, 1.0), (2.0, 2.0), (3.0, 3.0)):
        a = simulate(wall(z), K_KINECT, base, np.random.default_rng(2)) - z
        b = simulate(wall(z), K_KINECT, gained, np.random.default_rng(2)) - z
        assert float(b.std() / a.std()) == pytest.approx(gain, rel=0.05)


def test_dropout_rate_follows_depth_in_blobs():
    p = KinectV1Params(dropout_depths=(1.0, 3.0), dropout_rate=(0.05, 0.25), dropout_cell_px=8)
    for z, rate in ((1.0, 0.05), (2.0, 0.15), (3.0, 0.25)):
        holes = np.mean([dropout_mask(wall(z), p, np.random.default_rng(i)).mean() for i in range(6)])
        assert holes == pytest.approx(rate, abs=0.015)
    m = dropout_mask(wall(3.0), p, np.random.default_rng(0))
    # blobs: a hole's right neighbour is a hole far more often than the rate alone would give
    assert (m[:, 1:] & m[:, :-1]).sum() / m[:, :-1].sum() > 2 * 0.25


def test_bad_calibrated_values_are_refused():
    with pytest.raises(ParameterError, match="same length"):
        KinectV1Params(noise_gain_depths=(1.0, 2.0), noise_gain=(1.0,))
    with pytest.raises(ParameterError, match="ascending"):
        KinectV1Params(dropout_depths=(2.0, 1.0), dropout_rate=(0.1, 0.1))
    with pytest.raises(ParameterError, match=r"\[0, 1\]"):
        KinectV1Params(dropout_depths=(1.0,), dropout_rate=(1.5,))
    with pytest.raises(ParameterError, match="distortion_sd"):
        KinectV1Params(distortion_sd=-1.0)
    with pytest.raises(ParameterError, match="list of numbers"):
        KinectV1Params(noise_gain_depths="abc", noise_gain=(1.0,))
