"""Headless GL selection: OSMesa by default, EGL on request, clear errors naming the package."""

from simloc.render.gl import gl_error
from tests.conftest import run_cli

SMALL = ["render", "--frames", 4, "--sequences", 2, "--test-sequences", 1, "--width", 64, "--height", 48,
         "--workers", 1, "--no-progress"]


def test_egl_renders_the_same_depth_as_osmesa(tmp_path):
    import numpy as np

    from simloc.format import read_depth_png

    run_cli(*SMALL, "--out", tmp_path / "osmesa")
    run_cli(*SMALL, "--out", tmp_path / "egl", "--gl", "egl")
    a = read_depth_png(tmp_path / "osmesa" / "seq-01" / "frame-000001.depth.ideal.png")
    b = read_depth_png(tmp_path / "egl" / "seq-01" / "frame-000001.depth.ideal.png")
    assert np.mean(np.abs(a - b) <= 0.001) > 0.99


def test_unsupported_platform_in_environment_is_a_clear_error(tmp_path):
    p = run_cli(*SMALL, "--out", tmp_path / "x", check=False, env={"PYOPENGL_PLATFORM": "glx"})
    assert p.returncode == 2 and "PYOPENGL_PLATFORM=glx" in p.stderr and "osmesa or egl" in p.stderr


def test_missing_library_error_names_the_debian_package():
    e = gl_error("osmesa", ImportError("libOSMesa.so.8: cannot open shared object file"))
    assert "libosmesa6" in str(e) and "--gl egl" in str(e)
    e = gl_error("egl", OSError("libEGL.so.1 not found"))
    assert "libegl1 libegl-mesa0" in str(e) and "--gl osmesa" in str(e)
