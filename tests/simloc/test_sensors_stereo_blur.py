"""Stereo (StereoSGBM on a rendered pair), the paper's 11x11 convolved depth, and the hook for
external depth estimators."""

import numpy as np
import pytest

from simloc.format import write_depth_png
from simloc.geometry import look_at
from simloc.scene.build import build_scene
from simloc.scene.spec import parse_scene
from simloc.sensors import get_sensor
from simloc.sensors.base import FrameContext
from simloc.sensors.blur import box_blur_depth

W, H = 320, 240
K = np.array([[292.5, 0, 160.0], [0, 292.5, 120.0], [0, 0, 1.0]])

PLANE_SCENE = {
    "name": "plane",
    "materials": {"stone": {"texture": "noise", "color": [0.6, 0.5, 0.4], "params": {"scale": 0.05, "contrast": 1.0},
                            "density": 600}},
    "objects": [{"type": "box", "size": [6.0, 0.1, 4.0], "position": [0.0, 2.05, -2.0], "material": "stone"}],
    "lighting": {"ambient": 1.0},
}


@pytest.fixture(scope="module")
def plane_renderer():
    from simloc.render.renderer import Renderer

    built = build_scene(parse_scene(PLANE_SCENE))
    r = Renderer(built.geometry, W, H)
    yield r
    r.close()


@pytest.mark.parametrize("distance", [1.2, 2.0])
def test_stereo_depth_of_a_textured_plane_is_within_a_few_percent(plane_renderer, distance):
    # camera looks along +y at the plane's front face (y = 2.0), from y = 2.0 - distance
    T = look_at((0.0, 2.0 - distance, 0.0), (0.0, 2.0, 0.0))
    rgb, ideal, _ = plane_renderer.render(T, K)
    assert np.allclose(ideal[ideal > 0], distance, atol=1e-3)

    def render_view(T_world_cam, K_):
        c, d, _ = plane_renderer.render(T_world_cam, K_)
        return c, d

    ctx = FrameContext(K_depth=K, T_world_cam=T, rgb=rgb, render_view=render_view)
    depth = get_sensor("stereo").depth(ideal, ctx, np.random.default_rng(0))
    valid = depth > 0
    assert valid.mean() > 0.5  # a well-textured plane is mostly matched
    rel = np.abs(depth[valid] - distance) / distance
    assert np.median(rel) < 0.02
    assert np.mean(rel < 0.05) > 0.9


def test_stereo_needs_a_renderer():
    ctx = FrameContext(K_depth=K)
    with pytest.raises(Exception, match="needs a renderer"):
        get_sensor("stereo").depth(np.ones((H, W), np.float32), ctx, np.random.default_rng(0))


def test_box_blur_keeps_flat_regions_and_smears_edges():
    d = np.full((60, 80), 1.5, np.float32)
    d[:, 40:] = 3.0  # a depth edge
    d[5, 5] = 0.0  # an invalid pixel
    out = box_blur_depth(d, 11)
    assert np.allclose(out[20:40, 10:30], 1.5) and np.allclose(out[20:40, 50:70], 3.0)
    assert out[5, 5] == pytest.approx(1.5)  # zeros do not pull the average down
    between = out[30, 35:45]
    assert np.all((between > 1.5) & (between < 3.0))  # points floating between the surfaces
    assert np.count_nonzero((out > 1.6) & (out < 2.9)) == 60 * 10  # 5 columns either side


def test_blur11_sensor_applies_range_then_blur():
    d = np.full((40, 40), 2.0, np.float32)
    d[:, :5] = 5.0  # beyond 4 m: invalid before blurring
    out = get_sensor("blur11").depth(d, FrameContext(K_depth=K), np.random.default_rng(0))
    assert np.allclose(out[:, :], 2.0)  # the far pixels vanish instead of being averaged in


def test_external_sensor_reads_a_folder_of_depth_maps(tmp_path):
    (tmp_path / "seq-02").mkdir()
    truth = np.random.default_rng(1).uniform(1, 3, (H, W)).astype(np.float32)
    write_depth_png(tmp_path / "seq-02" / "frame-000007.depth.png", truth)
    s = get_sensor("external", dir=str(tmp_path))
    ctx = FrameContext(K_depth=K, sequence=2, frame_index=7)
    out = s.depth(np.zeros((H, W), np.float32), ctx, np.random.default_rng(0))
    assert np.abs(out - truth).max() <= 0.0005 + 1e-6  # millimetre PNG quantisation only
    with pytest.raises(Exception, match="frame-000008.depth.png"):
        s.depth(np.zeros((H, W), np.float32), FrameContext(K_depth=K, sequence=2, frame_index=8),
                np.random.default_rng(0))


def test_external_sensor_calls_module_function():
    s = get_sensor("external", fn="tests.external_depth_fixture:constant_depth")
    rgb = np.zeros((H, W, 3), np.uint8)
    out = s.depth(np.zeros((H, W), np.float32), FrameContext(K_depth=K, rgb=rgb), np.random.default_rng(0))
    assert np.all(out == 2.5)
    with pytest.raises(Exception, match="module:function"):
        get_sensor("external", fn="no_colon")
