"""Statistical and geometric properties of the Kinect v1 depth model (issue 3, §1 and §3)."""

from __future__ import annotations

import numpy as np
import pytest

from simloc.sensors import FrameContext, get_sensor
from simloc.sensors.base import FLAG_IR_ABSORBING, FLAG_SPECULAR
from simloc.sensors.kinect_v1 import (
    DEPTH_EFFECTS,
    KinectV1Params,
    incidence_cos,
    nguyen_axial_sigma,
    shadow_mask,
    shadow_width_px,
    simulate,
)
from simloc.sensors.synthetic import K_KINECT, box_on_wall, plane, tilted_plane, wall


def clipped_std(x: np.ndarray, k: float = 4.0) -> float:
    """Robust standard deviation: std after iteratively discarding samples beyond k sigma.

    (MAD and IQR are useless here: Kinect depth takes a few discrete values per depth.)
    """
    m, s = np.median(x), x.std()
    for _ in range(10):
        sel = x[np.abs(x - m) < k * s]
        m, s = sel.mean(), sel.std()
    return float(s)


def quantisation_step(depth: np.ndarray) -> float:
    """Median spacing between neighbouring distinct valid depth values, metres."""
    vals = np.unique(depth[depth > 0])
    return float(np.median(np.diff(vals)))


def interior(a: np.ndarray, m: int = 24) -> np.ndarray:
    return a[m:-m, m:-m]


@pytest.mark.parametrize("z", [1.0, 2.0, 3.0])
def test_wall_noise_matches_published_sigma(z):
    d = wall(z)
    out = simulate(d, K_KINECT, KinectV1Params(), np.random.default_rng(7))
    o, i = interior(out), interior(d)
    valid = o > 0
    assert valid.mean() > 0.99  # a wall in range facing the camera is measured everywhere
    sigma = clipped_std((o - i)[valid])
    published = nguyen_axial_sigma(z)
    assert abs(sigma - published) / published < 0.30, (z, sigma, published)
    # unbiased: the mean error is far below the noise
    assert abs(float(np.mean((o - i)[valid]))) < 0.2 * published


@pytest.mark.parametrize("z", [1.0, 2.0, 3.0])
def test_wall_quantisation_step(z):
    out = simulate(wall(z), K_KINECT, KinectV1Params(), np.random.default_rng(3))
    step = quantisation_step(out)
    expected = 2.85e-3 * z * z
    assert abs(step - expected) / expected < 0.15, (z, step, expected)


def test_noise_grows_with_noise_scale():
    d = wall(2.0)
    s = [clipped_std(interior(simulate(d, K_KINECT, KinectV1Params(noise_scale=k),
                                       np.random.default_rng(0)) - d).ravel())
         for k in (0.0, 1.0, 2.0)]
    assert s[0] < s[1] < s[2]
    # noise_scale 0 leaves only quantisation: uniform error within half a step
    step = 2.85e-3 * 4
    assert s[0] < step / np.sqrt(12) * 1.2


def _run_lengths_left_right(mask_row: np.ndarray, c0: int, c1: int) -> tuple[int, int]:
    """Invalid run length ending at column c0 (left of a box) and starting at c1 (right)."""
    left = 0
    while c0 - 1 - left >= 0 and mask_row[c0 - 1 - left]:
        left += 1
    right = 0
    while c1 + right < mask_row.size and mask_row[c1 + right]:
        right += 1
    return left, right


@pytest.mark.parametrize("z_box,z_wall", [(1.0, 2.0), (1.5, 3.0), (2.0, 3.5), (1.2, 1.6)])
def test_shadow_side_and_width(z_box, z_wall):
    c0, c1 = 260, 400
    d = box_on_wall(z_box, z_wall, box=(160, 320, c0, c1))
    only_shadows = KinectV1Params(off=tuple(e for e in DEPTH_EFFECTS if e != "shadows"))
    out = simulate(d, K_KINECT, only_shadows, np.random.default_rng(0))
    holes = out == 0
    predicted = shadow_width_px(K_KINECT[0, 0], 0.075, z_box, z_wall)
    # shadows only ever appear left of the box, in the box's rows, and nowhere else
    assert not holes[:160].any() and not holes[320:].any()
    assert not holes[:, c0:].any()
    for r in range(160, 320, 16):
        left, right = _run_lengths_left_right(holes[r], c0, c1)
        assert abs(left - predicted) <= 2, (r, left, predicted)
        assert right == 0


def test_full_model_holes_are_wider_on_the_shadow_side():
    c0, c1 = 260, 400
    z_box, z_wall = 1.5, 3.0
    d = box_on_wall(z_box, z_wall, box=(160, 320, c0, c1))
    out = simulate(d, K_KINECT, KinectV1Params(), np.random.default_rng(5))
    holes = out == 0
    predicted = shadow_width_px(K_KINECT[0, 0], 0.075, z_box, z_wall)
    wpx = int(predicted)
    left_band = holes[180:300, c0 - wpx:c0].mean()
    right_band = holes[180:300, c1:c1 + wpx].mean()
    assert left_band > 0.85 and right_band < 0.3, (left_band, right_band)
    # the hole left of the box spans the predicted shadow plus a few edge pixels
    left_runs = [_run_lengths_left_right(holes[r], c0, c1)[0] for r in range(180, 300, 4)]
    assert predicted - 2 <= np.median(left_runs) <= predicted + 6, (left_runs, predicted)


def _shadow_reference(depth: np.ndarray, fx: float, b: float) -> np.ndarray:
    """Obviously-correct shadow test: for each pixel, scan every pixel to its right."""
    h, w = depth.shape
    out = np.zeros((h, w), bool)
    for r in range(h):
        for u in range(w):
            if depth[r, u] <= 0:
                continue
            pu = u - fx * b / depth[r, u]
            for u2 in range(u + 1, w):
                if depth[r, u2] > 0 and u2 - fx * b / depth[r, u2] < pu - 1e-3:
                    out[r, u] = True
                    break
    return out


def test_shadow_mask_matches_reference_on_random_scenes():
    rng = np.random.default_rng(11)
    for _ in range(3):
        d = rng.uniform(0.5, 4.0, (12, 90)).astype(np.float32)
        d[rng.random(d.shape) < 0.1] = 0.0
        blocks = rng.uniform(0.5, 4.0, (12, 9)).repeat(10, axis=1).astype(np.float32)
        for depth in (d, blocks):
            np.testing.assert_array_equal(shadow_mask(depth, 585.0, 0.075),
                                          _shadow_reference(depth, 585.0, 0.075))


def test_all_off_and_zero_noise_is_identity():
    rng = np.random.default_rng(2)
    d = box_on_wall(1.2, 3.1)
    d[rng.random(d.shape) < 0.02] = 0.0
    d[:40] = 6.0  # out of range stays when "range" is off
    for s in (0.0, 1.0):
        out = simulate(d, K_KINECT, KinectV1Params(noise_scale=s, off=DEPTH_EFFECTS),
                       np.random.default_rng(0))
        assert out.dtype == np.float32
        np.testing.assert_array_equal(out, d)


def test_zero_noise_scale_is_deterministic_and_on_the_disparity_grid():
    d = tilted_plane(2.0, 40.0)
    p = KinectV1Params(noise_scale=0.0)
    a = simulate(d, K_KINECT, p, np.random.default_rng(0))
    b = simulate(d, K_KINECT, p, np.random.default_rng(99))
    np.testing.assert_array_equal(a, b)
    inv_steps = (1.0 / a[a > 0]) * (8 * 585.0 * 0.075)
    np.testing.assert_allclose(inv_steps, np.rint(inv_steps), atol=2e-3)


def test_same_seed_same_output_other_seed_differs():
    d = box_on_wall(1.4, 2.9)
    p = KinectV1Params()
    a = simulate(d, K_KINECT, p, np.random.default_rng(42))
    b = simulate(d, K_KINECT, p, np.random.default_rng(42))
    c = simulate(d, K_KINECT, p, np.random.default_rng(43))
    assert a.tobytes() == b.tobytes()
    assert (a != c).mean() > 0.1


def test_range_default_and_near_mode():
    depths = np.array([0.3, 0.38, 0.42, 0.6, 0.78, 0.82, 1.5, 2.9, 3.1, 3.9, 4.1, 5.0])
    d = np.repeat(depths, 40)[:, None].repeat(640, 1).astype(np.float32)  # 40-row bands
    for near, (lo, hi) in ((False, (0.8, 4.0)), (True, (0.4, 3.0))):
        p = KinectV1Params(noise_scale=0.0, near_mode=near, off=("right_columns",))
        out = simulate(d, K_KINECT, p, np.random.default_rng(0))
        valid = out > 0
        assert out[valid].min() >= lo and out[valid].max() <= hi
        for i, z in enumerate(depths):
            band = valid[i * 40 + 4:i * 40 + 36]
            assert band.mean() == (1.0 if lo <= z <= hi else 0.0), (near, z, band.mean())


def test_materials_and_right_columns():
    d = wall(2.0)
    flags = np.zeros(d.shape, np.uint8)
    flags[100:150, 100:200] = FLAG_IR_ABSORBING
    flags[300:350, 300:400] = FLAG_SPECULAR
    out = simulate(d, K_KINECT, KinectV1Params(off=("lateral",)), np.random.default_rng(0), flags)
    assert (out[100:150, 100:200] == 0).all() and (out[300:350, 300:400] == 0).all()
    assert (out[:, -8:] == 0).all() and (out[:, -9] > 0).mean() > 0.99
    assert (out[200:280, 100:500] > 0).all()
    kept = simulate(d, K_KINECT, KinectV1Params(off=("materials", "right_columns")),
                    np.random.default_rng(0), flags)
    assert (kept[100:150, 100:200] > 0).mean() > 0.99 and (kept[:, -8:] > 0).mean() > 0.99


def test_grazing_angle_drop():
    p = KinectV1Params(off=("right_columns",))
    steep = simulate(tilted_plane(2.0, 86.0), K_KINECT, p, np.random.default_rng(0))
    mild = simulate(tilted_plane(2.0, 50.0), K_KINECT, p, np.random.default_rng(0))
    assert (steep[:, 280:360] > 0).mean() < 0.05
    inside = tilted_plane(2.0, 50.0)
    ok = (inside > 1.0) & (inside < 3.8)
    assert (mild[ok] > 0).mean() > 0.95


def test_incidence_cos_of_known_planes():
    for angle in (0.0, 30.0, 60.0):
        a = np.radians(angle)
        n = np.array([np.sin(a), 0.0, np.cos(a)])
        d = plane(n, 2.0)
        c = incidence_cos(d, K_KINECT)
        u, v = np.meshgrid(np.arange(640), np.arange(480))
        r = np.stack([(u - 320) / 585.0, (v - 240) / 585.0, np.ones_like(u, float)], -1)
        expected = (r @ n) / np.linalg.norm(r, axis=-1)
        np.testing.assert_allclose(interior(c), interior(expected), atol=2e-3)


def test_edges_and_window_remove_thin_structures():
    d = wall(3.0)
    d[100:400, 300:302] = 1.5  # a 2-px-wide pole
    out = simulate(d, K_KINECT, KinectV1Params(off=("shadows",)), np.random.default_rng(0))
    assert (np.abs(out[120:380, 298:304] - 1.5) < 0.05).mean() < 0.1


def test_sensor_registry_params_round_trip():
    s = get_sensor("kinect_v1", noise_scale=2.0, off=["shadows", "vignetting"], near_mode=True)
    params = s.params()
    assert params["noise_scale"] == 2.0 and params["near_mode"] is True
    assert set(params["off"]) == {"shadows", "vignetting"}
    again = get_sensor("kinect_v1", **params)
    assert again.params() == params
    ctx = FrameContext(K_depth=K_KINECT)
    d = box_on_wall(1.5, 3.0)
    np.testing.assert_array_equal(s.depth(d, ctx, np.random.default_rng(1)),
                                  again.depth(d, ctx, np.random.default_rng(1)))
    # as `simloc render --sensor-param off=shadows,vignetting` passes it
    assert set(get_sensor("kinect_v1", off="shadows,vignetting").params()["off"]) == {"shadows", "vignetting"}
    with pytest.raises(ValueError, match="unknown effect"):
        get_sensor("kinect_v1", off=["shadowz"])
    with pytest.raises(ValueError, match="unknown parameter"):
        get_sensor("kinect_v1", noise=1.0)
    with pytest.raises(ValueError):
        get_sensor("kinect_v1", noise_scale=-1)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="shape"):
        simulate(np.zeros((4, 4, 1), np.float32), K_KINECT, KinectV1Params(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="material_flags"):
        simulate(wall(2.0), K_KINECT, KinectV1Params(), np.random.default_rng(0),
                 np.zeros((2, 2), np.uint8))
    out = simulate(np.full((48, 64), np.nan, np.float32), K_KINECT, KinectV1Params(),
                   np.random.default_rng(0))
    assert (out == 0).all()


@pytest.mark.parametrize("shape", [(1, 1), (7, 5), (3, 700), (121, 161)])
@pytest.mark.parametrize("cell", [1, 2, 6, 7])
def test_any_image_size_and_noise_cell(shape, cell):
    h, w = shape
    K = np.array([[0.9 * w, 0, w / 2], [0, 0.9 * w, h / 2], [0, 0, 1.0]])
    d = np.full(shape, 2.0, np.float32)
    d[h // 3:2 * h // 3, w // 3:2 * w // 3] = 1.2
    flags = np.zeros(shape, np.uint8)
    flags[0, 0] = FLAG_SPECULAR
    out = simulate(d, K, KinectV1Params(noise_cell_px=cell, right_columns=0), np.random.default_rng(0), flags)
    assert out.shape == shape and out.dtype == np.float32 and out[0, 0] == 0
    assert np.isfinite(out).all() and ((out == 0) | ((out >= 0.8) & (out <= 4.0))).all()
