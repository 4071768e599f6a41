"""The renderer's depth is exact: it equals ray casting, and views agree with each other."""

import numpy as np
import pytest

from simloc.geometry import invert_rigid, look_at

W, H = 160, 120
K = np.array([[146.25, 0, 80.0], [0, 146.25, 60.0], [0, 0, 1.0]])


@pytest.fixture(scope="module")
def renderer(room_built):
    from simloc.render.renderer import Renderer  # torch is already imported (conftest): the safe order

    r = Renderer(room_built.geometry, W, H)
    yield r
    r.close()


def pixel_rays(T_world_cam, uv):
    """World-space rays through pixel centres (u + 0.5, v + 0.5)."""
    pix = np.column_stack([uv[:, 0] + 0.5, uv[:, 1] + 0.5, np.ones(len(uv))])
    d_cam = pix @ np.linalg.inv(K).T  # z = 1
    d_world = d_cam @ T_world_cam[:3, :3].T
    return np.repeat(T_world_cam[None, :3, 3], len(uv), 0), d_world


@pytest.mark.parametrize("eye,target", [((2.0, 1.5, 1.4), (0.2, 2.5, 1.0)),
                                        ((2.5, 3.0, 1.5), (3.7, 2.6, 0.8)),
                                        ((1.5, 3.5, 1.3), (1.2, 4.7, 1.1))])
def test_rendered_depth_equals_trimesh_ray_casting(renderer, room_built, eye, target):
    T = look_at(eye, target)
    rgb, depth, flags = renderer.render(T, K)
    assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8 and depth.dtype == np.float32
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.integers(0, W, 400), rng.integers(0, H, 400)])
    origins, dirs = pixel_rays(T, uv)
    mesh = room_built.collision
    hits, ray_idx, _ = mesh.ray.intersects_location(origins, dirs / np.linalg.norm(dirs, axis=1, keepdims=True),
                                                    multiple_hits=False)
    # z along the optical axis of each hit
    z_ray = np.full(len(uv), np.nan)
    z_ray[ray_idx] = ((hits - T[:3, 3]) @ T[:3, :3])[:, 2]
    z_gl = depth[uv[:, 1], uv[:, 0]]
    ok = np.isfinite(z_ray)
    assert ok.mean() > 0.95  # a closed room: nearly every ray hits
    err = np.abs(z_gl[ok] - z_ray[ok])
    # away from depth edges the two agree to z-buffer precision; edges may pick the other surface
    assert np.median(err) < 1e-4
    assert np.mean(err < 2e-3) > 0.95


def test_multiview_consistency(renderer):
    """Back-project frame i's depth, move it into frame j: it lands on frame j's depth."""
    Ti = look_at((2.0, 2.0, 1.4), (0.3, 3.0, 0.9))
    Tj = look_at((2.1, 2.15, 1.45), (0.3, 2.8, 1.0))
    _, di, _ = renderer.render(Ti, K)
    _, dj, _ = renderer.render(Tj, K)
    v, u = np.nonzero(di > 0)
    z = di[v, u]
    pts_cam = np.column_stack([(u + 0.5 - K[0, 2]) / K[0, 0] * z, (v + 0.5 - K[1, 2]) / K[1, 1] * z, z])
    pts_world = pts_cam @ Ti[:3, :3].T + Ti[:3, 3]
    Tjc = invert_rigid(Tj)
    pj = pts_world @ Tjc[:3, :3].T + Tjc[:3, 3]
    uj = pj[:, 0] / pj[:, 2] * K[0, 0] + K[0, 2] - 0.5
    vj = pj[:, 1] / pj[:, 2] * K[1, 1] + K[1, 2] - 0.5
    ui, vi = np.rint(uj).astype(int), np.rint(vj).astype(int)
    inside = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H) & (pj[:, 2] > 0)
    assert inside.mean() > 0.7
    z_expected = dj[vi[inside], ui[inside]]
    rel = np.abs(pj[inside, 2] - z_expected) / z_expected
    # occlusions and sampling at edges account for the few points that disagree
    assert np.mean(rel < 0.01) > 0.9


def test_material_flags_mark_the_tv_screen(renderer):
    from simloc.sensors.base import FLAG_IR_ABSORBING, FLAG_SPECULAR

    _, depth, flags = renderer.render(look_at((2.0, 2.2, 1.3), (2.0, 0.2, 1.1)), K)
    tv = flags == (FLAG_IR_ABSORBING | FLAG_SPECULAR)
    assert 0.02 < tv.mean() < 0.5  # the screen is in view, not everywhere
    assert set(np.unique(flags)) <= {0, FLAG_IR_ABSORBING | FLAG_SPECULAR}
    assert np.all(depth[tv] > 0)  # flags mark surfaces, the ideal depth is still there


def test_torch_and_torchvision_then_opengl_in_one_process_renders():
    """Importing torch(vision) first, then creating the OSMesa context, must work (the other order crashed)."""
    import subprocess
    import sys

    code = (
        "import torch, torchvision\n"
        "import numpy as np\n"
        "from simloc.scene.build import build_scene\n"
        "from simloc.scene.library import resolve_scene\n"
        "from simloc.render.renderer import Renderer\n"
        "from simloc.geometry import look_at\n"
        "r = Renderer(build_scene(resolve_scene('room'), texel_scale=0.25).geometry, 64, 48)\n"
        "K = np.array([[58.5, 0, 32], [0, 58.5, 24], [0, 0, 1.0]])\n"
        "rgb, d, f = r.render(look_at((2, 2, 1.4), (0.3, 3, 0.9)), K)\n"
        "print('valid', float((d > 0).mean()))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert float(p.stdout.split()[-1]) > 0.9
