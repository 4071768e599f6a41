"""The render path's optimised steps give the same bits as the plain code they replaced
(kept here as references): depth read-back, flags from alpha, RGB from RGBA, depth to
millimetres, colour noise look-up, the camera poses of a planned trajectory. The bytes of whole renders are pinned by
test_render_cli.py (workers, resume, shards) and by benchmarks/render.py's before/after runs."""

import numpy as np
import pytest

from simloc.format import encode_depth_mm
from simloc.geometry import look_at, look_at_many
from simloc.scene.build import alpha_to_flags
from simloc.sensors import color_camera

ZNEAR, ZFAR = 0.05, 50.0


def pyrender_depth(buf, h, w, znear, zfar):
    """pyrender's read_depth_buf conversion, as pyrender 0.1.45-0.1.50 write it."""
    depth_im = np.flip(np.frombuffer(buf, dtype=np.float32).reshape((h, w)), axis=0)
    inf_inds = depth_im == 1.0
    depth_im = 2.0 * depth_im - 1.0
    noninf = np.logical_not(inf_inds)
    depth_im[noninf] = (2.0 * znear * zfar) / (zfar + znear - depth_im[noninf] * (zfar - znear))
    depth_im[inf_inds] = 0.0
    return depth_im.astype(np.float32)


def encode_depth_mm_plain(depth_m):
    d = np.asarray(depth_m, dtype=np.float32)
    with np.errstate(over="ignore"):  # float32's largest values overflow to inf: invalid, as in the product
        mm = d * np.float32(1000.0) + np.float32(0.5)
    valid = (mm >= 1.0) & (mm < 65535)
    return np.where(valid, mm, 65535).astype(np.uint16)


def look_at_plain(eye, target, up=(0.0, 0.0, 1.0), roll=0.0):
    """simloc.geometry.look_at as it was written for one pose (before look_at_many)."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z = z / np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    if roll:
        c, s = np.cos(roll), np.sin(roll)
        R = R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = eye
    return T


def test_look_at_many_is_look_at_pose_by_pose_bit_for_bit():
    """Trajectories are planned with look_at_many; their pose files must stay what the per-pose
    loop wrote: random eyes and directions of all lengths, rolls (some exactly 0), straight up
    and down, another up vector."""
    rng = np.random.default_rng(11)
    n = 4000
    eyes = rng.normal(size=(n, 3)) * rng.uniform(0.1, 20.0, (n, 1))
    d = rng.normal(size=(n, 3)) * rng.uniform(1e-3, 5.0, (n, 1))
    d[:20, :2] = 0.0  # vertical views take the other horizontal axis
    rolls = np.where(rng.random(n) < 0.3, 0.0, rng.normal(0.0, 0.2, n))
    for up in ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)):
        T = look_at_many(eyes, eyes + d, up=up, rolls=rolls)
        ref = np.stack([look_at_plain(e, e + v, up=up, roll=r) for e, v, r in zip(eyes, d, rolls)])
        assert T.tobytes() == ref.tobytes()
        assert look_at(eyes[0], eyes[0] + d[0], up=up, roll=rolls[0]).tobytes() == ref[0].tobytes()


def depth_buffers(rng):
    """Window depths as a z-buffer holds them: uniform, crowded near 1 (far surfaces), exact 0 and 1."""
    h, w = 48, 64
    yield rng.random((h, w), dtype=np.float32)
    near_one = (1 - rng.random((h, w), dtype=np.float32) ** 4 * 1e-3).astype(np.float32)
    near_one[rng.random((h, w)) < 0.2] = 1.0
    yield near_one
    yield np.array([[0.0, 1.0, np.nextafter(np.float32(1), np.float32(0)), 0.5]] * 4, np.float32)


def test_linear_depth_is_pyrenders_conversion_bit_for_bit():
    from simloc.render.renderer import linear_depth

    rng = np.random.default_rng(0)
    for z_window in depth_buffers(rng):
        h, w = z_window.shape
        buf = z_window.tobytes()
        fast = linear_depth(buf, h, w, ZNEAR, ZFAR)
        ref = pyrender_depth(buf, h, w, ZNEAR, ZFAR)
        assert fast.dtype == np.float32 and fast.flags.c_contiguous
        assert fast.tobytes() == ref.tobytes()
    # planted bugs are seen: rows not flipped, the conversion done in float64
    buf = rng.random((48, 64), dtype=np.float32).tobytes()
    ref = pyrender_depth(buf, 48, 64, ZNEAR, ZFAR)
    assert linear_depth(buf, 48, 64, ZNEAR, ZFAR)[::-1].tobytes() != ref.tobytes()
    d = np.frombuffer(buf, np.float32).reshape(48, 64)[::-1].astype(np.float64) * 2 - 1
    f64 = (2 * ZNEAR * ZFAR / (ZFAR + ZNEAR - d * (ZFAR - ZNEAR))).astype(np.float32)
    assert f64.tobytes() != ref.tobytes()


def test_alpha_table_is_alpha_to_flags():
    from simloc.render.renderer import _ALPHA_FLAGS

    every = np.arange(256, dtype=np.uint8)
    np.testing.assert_array_equal(_ALPHA_FLAGS, alpha_to_flags(every))
    assert set(np.unique(_ALPHA_FLAGS)) == {0, 1, 2, 3}  # all four flag combinations are reachable


def test_renderer_output_equals_pyrenders_own_read_back(room_built):
    """Renderer.render's RGB, depth and flags against pyrender's read_depth_buf and a plain RGBA read."""
    from simloc.render.renderer import Renderer

    w, h = 96, 72
    K = np.array([[87.75, 0, 48.0], [0, 87.75, 36.0], [0, 0, 1.0]])
    r = Renderer(room_built.geometry, w, h)  # chooses the GL platform: OpenGL is imported after it
    GL = r._GL
    try:
        T = look_at((2.0, 1.5, 1.4), (0.2, 2.5, 1.0))
        rgb, depth, flags = r.render(T, K)
        if r._r._platform.supports_framebuffers():
            pytest.skip("EGL reads back through pyrender's own offscreen path")
        r._r._platform.make_current()
        try:
            ref_depth = r._r._renderer.read_depth_buf()
            buf = GL.glReadPixels(0, 0, w, h, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE)
        finally:
            r._r._platform.make_uncurrent()
    finally:
        r.close()
    rgba = np.frombuffer(buf, np.uint8).reshape(h, w, 4)[::-1]
    assert depth.tobytes() == ref_depth.astype(np.float32).tobytes()
    assert rgb.tobytes() == np.ascontiguousarray(rgba[..., :3]).tobytes()
    np.testing.assert_array_equal(flags, alpha_to_flags(rgba[..., 3]))
    assert (depth > 0).mean() > 0.9 and rgb.std() > 5  # a real view, not an empty frame


def test_encode_depth_mm_is_the_plain_formula():
    rng = np.random.default_rng(1)
    edge = np.array([0, 0.0005, np.nextafter(np.float32(0.0005), np.float32(0)), 0.00049, 0.001, 1.0,
                     65.5344, 65.53449, 65.5345, 65.535, 65.5355, 70.0, -1.0, np.inf, -np.inf, np.nan,
                     np.finfo(np.float32).max, np.finfo(np.float32).tiny], np.float32)
    noisy = (rng.standard_normal((60, 80)) * 40).astype(np.float32)
    for d in (edge, rng.random((60, 80), dtype=np.float32) * 8, noisy):
        np.testing.assert_array_equal(encode_depth_mm(d), encode_depth_mm_plain(d))
    # float64 input is read as float32, as before
    d64 = rng.random((10, 10)) * 5
    np.testing.assert_array_equal(encode_depth_mm(d64), encode_depth_mm_plain(d64))


def test_colour_noise_lookup_is_the_plain_table_lookup():
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    shot, read = (0.0104, 0.0066, 0.0106), (0.0045, 0.0038, 0.005)
    out = color_camera.add_sensor_noise(img, shot, read, 1.0, np.random.default_rng(7))
    tables = color_camera._noise_tables(shot, read, 1.0)
    b = np.frombuffer(np.random.default_rng(7).bytes(img.size), np.uint8).reshape(img.shape)
    ref = np.stack([tables[c][(img[..., c].astype(np.int64) << 8) | b[..., c]] for c in range(3)], axis=-1)
    np.testing.assert_array_equal(out, ref)
    assert (out != img).mean() > 0.3  # noise was added


def test_inverse_depth_is_the_masked_divide():
    from simloc.sensors.kinect_v1 import _inverse_depth

    rng = np.random.default_rng(3)
    z = (rng.random((60, 80)) * 5).astype(np.float32)
    z[rng.random(z.shape) < 0.3] = 0.0
    z[0, :4] = [np.float32(-0.0), np.finfo(np.float32).tiny, 1e-45, np.finfo(np.float32).max]
    with np.errstate(over="ignore"):  # 1 / 1e-45 is inf in float32, as in the product
        ref = np.divide(np.float32(1.0), z, out=np.zeros_like(z), where=z > 0)
    assert _inverse_depth(z).tobytes() == ref.tobytes()


def test_ideal_sensor_is_the_plain_range_mask():
    from simloc.sensors.ideal import IdealSensor

    rng = np.random.default_rng(4)
    d = (rng.random((60, 80)) * 6).astype(np.float32)
    d[0, :5] = [0.0, 0.8, 4.0, np.nextafter(np.float32(0.8), np.float32(0)), np.nan]
    ref = d.copy()
    ref[(d < 0.8) | (d > 4.0)] = 0.0
    out = IdealSensor().depth(d, None, None)
    assert out.dtype == np.float32 and out.tobytes() == ref.tobytes()
