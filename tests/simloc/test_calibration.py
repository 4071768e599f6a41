"""`simloc calibrate` on the committed TUM RGB-D frame (tests/data/tum-kinect-v1), on a generated
NYU raw frame, and (opt-in, SIMLOC_REALDATA=DIR) on the real TUM and NYU frames."""

from __future__ import annotations

import json

import numpy as np
import pytest

from simloc.commands.cli import main
from simloc.sensors.calibration import (
    STEP_DEPTHS,
    calibrate,
    find_real_frames,
    geometry_from_real,
    load_real_frames,
    quantisation_step,
    read_nyu_raw_depth,
    read_tum_depth,
)
from tests.conftest import TUM_FRAMES, realdata, write_nyu_raw_pgm

TUM_DEPTH = TUM_FRAMES / "TUM_depth.png"


def _check_steps(comps) -> int:
    checked = 0
    for c in comps:
        for z in STEP_DEPTHS:
            real, sim = c.real.steps_mm[z], c.sim.steps_mm[z]
            if np.isfinite(real):
                assert abs(sim - real) / real <= 0.15, (c.name, z, real, sim)
                checked += 1
        # holes near depth edges within a factor 1.5 of the real frame's
        assert 1 / 1.5 < c.sim.edge_hole_fraction / c.real.edge_hole_fraction < 1.5
    return checked


def test_committed_tum_frame_reads_as_sources_say():
    tum = read_tum_depth(TUM_DEPTH)
    assert tum.shape == (480, 640)
    assert abs((tum == 0).mean() - 0.19) < 0.01  # 19 % invalid
    v = tum[tum > 0]
    assert 1.0 < v.min() and v.max() < 10.0 and 1.5 < np.median(v) < 3.0  # metres = value / 5000


def test_nyu_raw_pgm_is_little_endian_despite_its_header(tmp_path):
    rng = np.random.default_rng(0)
    raw = rng.integers(839, 1085, (48, 64)).astype(np.uint16)  # 1.4-44 m; 2047 marks holes
    raw[rng.random(raw.shape) < 0.07] = 2047
    path = write_nyu_raw_pgm(tmp_path / "NYU_depth.pgm", raw)
    assert path.read_bytes().startswith(b"P5 64 48 65535\n")
    z = read_nyu_raw_depth(path)
    valid = raw < 2047
    assert ((z == 0) == ~valid).all()
    np.testing.assert_allclose(z[valid], 351.3 / (1092.5 - raw[valid].astype(np.float64)), rtol=1e-5)
    assert 1.0 < z[valid].min() and z[valid].max() < 50.0  # big-endian samples would give nonsense


def test_folders_are_searched_for_known_frames(tmp_path):
    (tmp_path / "tum-kinect-v1").mkdir()
    (tmp_path / "tum-kinect-v1" / "TUM_depth.png").symlink_to(TUM_DEPTH)
    (tmp_path / "nyu-kinect-v1").mkdir()
    write_nyu_raw_pgm(tmp_path / "nyu-kinect-v1" / "NYU_depth.pgm", np.full((48, 64), 1000, np.uint16))
    found = find_real_frames(tmp_path)
    assert [p.name for p in found] == ["TUM_depth.png", "NYU_depth.pgm"]  # TUM first, always
    frames = load_real_frames([tmp_path / "nyu-kinect-v1", TUM_DEPTH])
    assert [f.name for f in frames] == ["NYU", "TUM"] and frames[0].K[0, 0] == 582.62
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no real Kinect v1 depth frame"):
        find_real_frames(tmp_path / "empty")
    with pytest.raises(FileNotFoundError, match="simloc calibrate tests/data/tum-kinect-v1"):
        find_real_frames([])


def test_rebuilt_geometry_has_no_holes_and_keeps_the_view():
    tum = read_tum_depth(TUM_DEPTH)
    geo = geometry_from_real(tum)
    assert (geo > 0).all() and np.isfinite(geo).all()
    valid = tum > 0
    assert np.median(np.abs(geo - tum)[valid]) < 0.01


def test_simulated_quantisation_step_within_15_percent_of_the_tum_frame():
    assert _check_steps(calibrate(TUM_FRAMES)) == 4  # a surface at all four depths


def test_simulated_quantisation_step_within_15_percent_of_real_tum_and_nyu():
    """Opt-in (SIMLOC_REALDATA=DIR): both real Kinect v1 frames."""
    comps = calibrate(realdata())
    assert [c.name for c in comps] == ["TUM", "NYU"]
    assert _check_steps(comps) >= 7  # TUM at all four depths, NYU at three (no surface at 2.0 m)


def test_quantisation_step_of_a_synthetic_comb():
    levels = 1.0 / (np.arange(100, 200) / 350.0)
    d = np.repeat(levels, 50).astype(np.float32)
    z = 2.6
    assert abs(quantisation_step(d, z) - z * z / 350.0) / (z * z / 350.0) < 0.05


def test_calibrate_cli_writes_table_figure_and_json(tmp_path, capsys):
    fig, js = tmp_path / "cal.png", tmp_path / "cal.json"
    assert main(["calibrate", str(TUM_FRAMES), "--figure", str(fig), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "quantisation step at 2.6 m" in out and "TUM real" in out and "NYU" not in out
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(js.read_text())
    assert set(data) == {"TUM", "step_relative_error"}
    # --realdata (the older spelling) gives the same numbers
    js2 = tmp_path / "cal2.json"
    assert main(["calibrate", "--realdata", str(TUM_FRAMES), "--figure", str(fig), "--json", str(js2)]) == 0
    assert json.loads(js2.read_text()) == data


def test_calibrate_cli_without_frames_says_what_to_pass(capsys):
    assert main(["calibrate", "--figure", "unused.png"]) == 2
    assert "simloc calibrate tests/data/tum-kinect-v1" in capsys.readouterr().err
