"""simloc figure conv-depth: the paper's Fig. 2 from a rendered dataset."""

import numpy as np

from simloc.sensors.blur import box_blur_depth
from simloc.sensors.figures import backproject, edge_fraction
from tests.conftest import run_main


def test_backprojection_of_a_fronto_parallel_plane_is_flat():
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    P = backproject(np.full((48, 64), 2.0, np.float32), K)
    assert P.shape == (48 * 64, 3) and np.allclose(P[:, 2], 2.0)
    assert abs(P[:, 0].mean()) < 1e-9 and np.ptp(P[:, 0]) < 2.0 * 64 / 100


def test_backprojection_puts_every_pixel_on_its_ray():
    """Each point projects back onto its own pixel centre (u + 0.5, v + 0.5) at its own depth, with
    fx != fy, cx != cy and a non-square image, so a swapped or dropped term cannot pass."""
    K = np.array([[120.0, 0, 30.5], [0, 90.0, 17.0], [0, 0, 1]])
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 4.0, (36, 52)).astype(np.float32)
    depth[5, 7] = 0.0  # invalid pixels are left out
    P = backproject(depth, K)
    v, u = np.nonzero(depth > 0)
    assert len(P) == depth.size - 1
    np.testing.assert_allclose(P[:, 2], depth[v, u])
    np.testing.assert_allclose(K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2], u + 0.5, atol=1e-4)
    np.testing.assert_allclose(K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2], v + 0.5, atol=1e-4)
    # the top-left pixel centre, by hand: x = (0.5 - 30.5) / 120 z, y = (0.5 - 17) / 90 z
    z = depth[0, 0]
    np.testing.assert_allclose(P[0], [-30.0 / 120 * z, -16.5 / 90 * z, z], rtol=1e-6)


def test_convolution_smears_only_at_depth_edges():
    d = np.full((50, 50), 1.0, np.float32)
    assert edge_fraction(d, box_blur_depth(d, 11)) == 0.0
    d[:, 25:] = 2.0
    assert edge_fraction(d, box_blur_depth(d, 11)) > 0.1


def test_conv_depth_command_writes_a_png(small_dataset, tmp_path):
    out = tmp_path / "fig2.png"
    p = run_main("figure", "conv-depth", "--data", small_dataset, "--frame", "1/5", "--out", out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "smeared" in p.stdout
    bad = run_main("figure", "conv-depth", "--data", small_dataset, "--frame", "1/999", "--out", out, check=False)
    assert bad.returncode == 2 and "frame-000999.depth.png" in bad.stderr
    bad = run_main("figure", "conv-depth", "--data", small_dataset, "--frame", "x", check=False)
    assert bad.returncode == 2 and "SEQ/INDEX" in bad.stderr
