"""The kinect_v1 colour camera: each effect switchable, seeded, and doing what it says (§5)."""

from __future__ import annotations

import numpy as np
import pytest

from simloc.sensors import FrameContext, get_sensor
from simloc.sensors.color_camera import (
    COLOR_EFFECTS,
    ColorParams,
    blur_vector_px,
    simulate_color,
)
from simloc.sensors.synthetic import K_KINECT

ALL_BUT = {e: tuple(x for x in COLOR_EFFECTS if x != e) for e in COLOR_EFFECTS}


def ctx(**kw):
    base = dict(K_depth=K_KINECT, seed=5, sequence=1, frame_index=0)
    base.update(kw)
    return FrameContext(**base)


def grey(v=128, h=480, w=640):
    return np.full((h, w, 3), v, np.uint8)


def test_everything_off_is_identity():
    rgb = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    out = simulate_color(rgb, ctx(), ColorParams(off=COLOR_EFFECTS), np.random.default_rng(0))
    np.testing.assert_array_equal(out, rgb)


@pytest.mark.parametrize("v", [40, 128, 220])
def test_shot_and_read_noise_follow_icl_nuim(v):
    p = ColorParams(off=ALL_BUT["color_noise"])
    out = simulate_color(grey(v), ctx(), p, np.random.default_rng(1)).astype(np.float64)
    x = v / 255.0
    for c in range(3):
        expected = (p.shot_noise[c] * np.sqrt(x) + p.read_noise[c]) * 255.0
        measured = out[..., c].std()
        # the 8-bit rounding adds 1/12 level^2 of variance
        assert abs(measured - np.sqrt(expected**2 + 1 / 12)) < 0.15 * expected + 0.1, (c, measured, expected)
        assert abs(out[..., c].mean() - v) < 0.1


def test_same_seed_same_bytes():
    rgb = np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    T0, T1 = np.eye(4), np.eye(4)
    T1[0, 3] = 0.05
    c = ctx(T_world_cam=T1, T_world_cam_prev=T0, frame_index=17)
    a = simulate_color(rgb, c, ColorParams(jpeg_quality=80), np.random.default_rng(3))
    b = simulate_color(rgb, c, ColorParams(jpeg_quality=80), np.random.default_rng(3))
    d = simulate_color(rgb, c, ColorParams(jpeg_quality=80), np.random.default_rng(4))
    assert a.tobytes() == b.tobytes() and a.tobytes() != d.tobytes()


def test_exposure_and_white_balance_drift_is_slow_and_a_function_of_the_frame_index():
    p = ColorParams(off=("color_noise", "motion_blur", "vignetting"), exposure_drift=0.1, wb_drift=0.05)

    def mean_rgb(i, seed=5):
        return simulate_color(grey(128, 8, 8), ctx(frame_index=i, seed=seed), p,
                              np.random.default_rng(0)).reshape(-1, 3).mean(0)

    frames = [mean_rgb(i) for i in range(0, 900, 30)]  # 30 s at 30 fps
    means = np.array(frames)
    assert means.std(axis=0).min() > 2.0  # it drifts
    # slow: consecutive frames change by far less than the whole drift
    steps = [np.abs(mean_rgb(i + 1) - mean_rgb(i)).max() for i in range(100, 110)]
    assert max(steps) < 2.0
    # no state: frame 300 is the same whether or not other frames were made before
    np.testing.assert_array_equal(mean_rgb(300), frames[10])
    # the white balance moves red and blue apart from green
    assert np.abs(means[:, 0] - means[:, 1]).max() > 1.0
    # another seed, another drift
    assert np.abs(mean_rgb(300, seed=6) - frames[10]).max() > 0
    # without a frame index there is no drift
    none = simulate_color(grey(128, 8, 8), ctx(frame_index=None), p, np.random.default_rng(0))
    assert (none == 128).all()


def test_vignetting_darkens_corners_only():
    out = simulate_color(grey(200), ctx(), ColorParams(off=ALL_BUT["vignetting"]), np.random.default_rng(0))
    assert out[240, 320].mean() >= 199 and out[0, 0].mean() < 200 * 0.8


@pytest.mark.parametrize("k", [0.25, 0.4])
def test_vignetting_is_one_minus_k_r_squared(k):
    """out / in = 1 - k r^2 with r = 1 at the corner pixels, r = 0 at the image centre (0.25 is
    the default): at the centre, the edge midpoints and the corners, to one grey level."""
    h, w = 480, 640
    params = ColorParams(off=ALL_BUT["vignetting"]) if k == 0.25 else ColorParams(off=ALL_BUT["vignetting"],
                                                                                 vignetting=k)
    out = simulate_color(grey(200, h, w), ctx(), params, np.random.default_rng(0)).astype(float)
    cy, cx = (h - 1) / 2, (w - 1) / 2
    corner2 = cx**2 + cy**2
    for v, u in [(0, 0), (h - 1, w - 1), (0, w - 1), (int(cy), 0), (0, int(cx)), (int(cy), int(cx)), (100, 500)]:
        r2 = ((u - cx) ** 2 + (v - cy) ** 2) / corner2
        assert abs(out[v, u].mean() - 200 * (1 - k * r2)) <= 1.0, (v, u, out[v, u], 200 * (1 - k * r2))
    assert abs(out[0, 0].mean() - 200 * (1 - k)) <= 1.0  # the corner: exactly the parameter


def test_motion_blur_follows_the_trajectory_velocity():
    rgb = np.zeros((120, 160, 3), np.uint8)
    rgb[:, 80:] = 255  # a vertical edge
    p = ColorParams(off=ALL_BUT["motion_blur"], exposure_s=0.03)
    T0 = np.eye(4)
    still = simulate_color(rgb, ctx(T_world_cam=T0, T_world_cam_prev=T0), p, np.random.default_rng(0))
    np.testing.assert_array_equal(still, rgb)
    T1 = np.eye(4)
    T1[0, 3] = 0.02  # 2 cm per frame to the right: the image moves left
    K = np.array([[146.25, 0, 80], [0, 146.25, 60], [0, 0, 1.0]])
    c = FrameContext(K_depth=K, T_world_cam=T1, T_world_cam_prev=T0, fps=30.0)
    vec = blur_vector_px(c, rgb.shape, p.exposure_s, p.blur_depth_m)
    assert vec[0] < -1.0 and abs(vec[1]) < 1e-6
    expected_len = 146.25 * 0.02 / 2.0 * (0.03 * 30)
    assert abs(np.hypot(*vec) - expected_len) < 0.05
    moving = simulate_color(rgb, c, p, np.random.default_rng(0))
    row = moving[60, :, 0].astype(int)
    ramp = np.flatnonzero((row > 10) & (row < 245))
    assert 1 <= ramp.size <= int(np.ceil(expected_len)) + 2  # a ramp as wide as the motion
    assert (moving[:, :70] == 0).all() and (moving[:, 90:] == 255).all()


def test_jpeg_only_when_asked():
    rgb = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    off = tuple(e for e in COLOR_EFFECTS if e != "jpeg")
    assert (simulate_color(rgb, ctx(), ColorParams(off=off), np.random.default_rng(0)) == rgb).all()
    j = simulate_color(rgb, ctx(), ColorParams(off=off, jpeg_quality=50), np.random.default_rng(0))
    assert (j != rgb).mean() > 0.5


def test_sensor_color_and_bad_input():
    s = get_sensor("kinect_v1", off=["jpeg"], color_noise_scale=0.5)
    out = s.color(grey(100, 48, 64), ctx(), np.random.default_rng(0))
    assert out.shape == (48, 64, 3) and out.dtype == np.uint8
    with pytest.raises(ValueError):
        s.color(np.zeros((4, 4), np.uint8), ctx(), np.random.default_rng(0))
    with pytest.raises(ValueError):
        ColorParams(vignetting=1.5)
