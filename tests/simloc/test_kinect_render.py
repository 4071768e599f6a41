"""kinect_v1 inside the renderer and `simloc degrade` on a rendered dataset (slow: renders)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from simloc.format import read_color, read_depth_png
from tests.conftest import run_cli

pytestmark = pytest.mark.slow

SMALL = ["--scene", "room", "--frames", 24, "--sequences", 2, "--test-sequences", 1, "--no-progress"]


def _frames(root):
    return sorted(root.glob("seq-*/frame-*.depth.png"))


def _check_kinect_depth(depth_png):
    ideal = read_depth_png(str(depth_png).replace(".depth.png", ".depth.ideal.png"))
    depth = read_depth_png(depth_png)
    valid = depth > 0
    assert (depth[:, -8:] == 0).all()
    assert 0.4 < valid.mean() < 0.995
    assert depth[valid].min() >= 0.8 and depth[valid].max() <= 4.0
    err = np.abs(depth - ideal)[valid & (ideal > 0)]
    assert np.median(err) < 0.02 and (err > 0).mean() > 0.3
    return depth


def test_render_with_kinect_v1_and_degrade_an_ideal_render(tmp_path):
    ideal, direct, degraded = tmp_path / "ideal", tmp_path / "direct", tmp_path / "degraded"
    run_cli("render", *SMALL, "--sensor", "ideal", "--out", ideal)
    run_cli("render", *SMALL, "--sensor", "kinect_v1", "--out", direct)
    run_cli("degrade", "--in", ideal, "--out", degraded, "--noise-scale", "1.5")
    m = json.loads((direct / "manifest.json").read_text())
    assert m["sensor"]["name"] == "kinect_v1" and m["sensor"]["params"]["noise_scale"] == 1.0
    md = json.loads((degraded / "manifest.json").read_text())
    assert md["complete"] and md["sensor"]["params"]["noise_scale"] == 1.5
    assert md["degraded_from"]["sensor"]["name"] == "ideal"
    assert len(_frames(direct)) == len(_frames(degraded)) == 24
    for f in _frames(direct)[::5]:
        _check_kinect_depth(f)
        # the colour camera adds noise, vignetting and drift: close to the ideal colour, not equal
        rel = f.relative_to(direct)
        c_k = read_color(str(f).replace(".depth.png", ".color.png")).astype(float)
        c_i = read_color(str(ideal / rel).replace(".depth.png", ".color.png")).astype(float)
        diff = np.abs(c_k - c_i).mean()
        assert 0.3 < diff < 25.0, diff
    for f in _frames(degraded)[::5]:
        _check_kinect_depth(f)
