"""`simloc calibrate` against the real Kinect v1 frames in ../shared/realdata (issue 3, §2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from simloc.commands.cli import main
from simloc.sensors.calibration import (
    DEFAULT_REALDATA,
    STEP_DEPTHS,
    calibrate,
    geometry_from_real,
    quantisation_step,
    read_nyu_raw_depth,
    read_tum_depth,
)

pytestmark = pytest.mark.skipif(not (DEFAULT_REALDATA / "tum-kinect-v1").is_dir(),
                                reason="shared/realdata is not available")


def test_real_frame_readers_match_sources_md():
    tum = read_tum_depth(DEFAULT_REALDATA / "tum-kinect-v1" / "TUM_depth.png")
    nyu = read_nyu_raw_depth(DEFAULT_REALDATA / "nyu-kinect-v1" / "NYU_depth.pgm")
    assert tum.shape == nyu.shape == (480, 640)
    assert abs((tum == 0).mean() - 0.19) < 0.01  # SOURCES.md: 19 % invalid
    assert abs((nyu == 0).mean() - 0.072) < 0.002  # SOURCES.md: 7.2 % (raw 2047)
    # little-endian samples give indoor depths; big-endian would give nonsense
    v = nyu[nyu > 0]
    assert 0.5 < v.min() and v.max() < 12.0 and 1.0 < np.median(v) < 5.0


def test_rebuilt_geometry_has_no_holes_and_keeps_the_view():
    tum = read_tum_depth(DEFAULT_REALDATA / "tum-kinect-v1" / "TUM_depth.png")
    geo = geometry_from_real(tum)
    assert (geo > 0).all() and np.isfinite(geo).all()
    valid = tum > 0
    assert np.median(np.abs(geo - tum)[valid]) < 0.01


def test_simulated_quantisation_step_within_15_percent_of_real():
    comps = calibrate()
    checked = 0
    for c in comps:
        for z in STEP_DEPTHS:
            real, sim = c.real.steps_mm[z], c.sim.steps_mm[z]
            if np.isfinite(real):
                assert abs(sim - real) / real <= 0.15, (c.name, z, real, sim)
                checked += 1
        # holes near depth edges within a factor 1.5 of the real frame's
        assert 1 / 1.5 < c.sim.edge_hole_fraction / c.real.edge_hole_fraction < 1.5
    assert checked >= 7  # TUM at all four depths, NYU at three (no surface at 2.0 m)


def test_quantisation_step_of_a_synthetic_comb():
    levels = 1.0 / (np.arange(100, 200) / 350.0)
    d = np.repeat(levels, 50).astype(np.float32)
    z = 2.6
    assert abs(quantisation_step(d, z) - z * z / 350.0) / (z * z / 350.0) < 0.05


def test_calibrate_cli_writes_table_figure_and_json(tmp_path, capsys):
    fig, js = tmp_path / "cal.png", tmp_path / "cal.json"
    assert main(["calibrate", "--figure", str(fig), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "quantisation step at 2.6 m" in out and "TUM real" in out
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(js.read_text())
    assert set(data) >= {"TUM", "NYU", "step_relative_error"}
