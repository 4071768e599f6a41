"""A twin's hole map (simloc.sensors.hole_map): counts per world voxel recovered at another pose,
file round trip, refusal of a malformed file, and the appearance term's `surface` feature."""

from __future__ import annotations

import numpy as np
import pytest

from simloc.errors import ParameterError
from simloc.sensors.base import FrameContext, get_sensor
from simloc.sensors.hole_map import PRIOR_WEIGHT, HoleMap, load_hole_map
from simloc.sensors.kinect_v1 import DEPTH_EFFECTS, KinectV1Params, simulate
from simloc.sensors.profile import read_profile, write_profile
from simloc.sensors.synthetic import K_KINECT, wall


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def _patch_holes(T: np.ndarray, z: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """A wall at z and its holes: the world strip 0 <= X < 0.3 m (a surface that loses the pattern)."""
    ref = wall(z)
    v, u = np.mgrid[0:480, 0:640]
    X = (u - K_KINECT[0, 2]) / K_KINECT[0, 0] * z + T[0, 3]
    return ref, (X >= 0.0) & (X < 0.3)


def test_map_recovers_a_surface_that_loses_the_pattern_at_a_new_pose():
    views = []
    for x in (-0.2, 0.0, 0.25):
        ref, holes = _patch_holes(_pose(x))
        views.append((ref, holes, ref > 0, K_KINECT, _pose(x)))
    m = HoleMap.build(views, voxel=0.02)
    assert m.prior == pytest.approx(np.mean([v[1].mean() for v in views]))
    ref, holes = _patch_holes(_pose(0.1))
    f = m.frequency(ref, K_KINECT, _pose(0.1))
    near_edge = holes & ~np.roll(holes, 3, 1) | holes & ~np.roll(holes, -3, 1)  # voxels the strip edge cuts
    inside, outside = f[holes & ~near_edge], f[~holes & ~np.roll(holes, 3, 1) & ~np.roll(holes, -3, 1)]
    assert inside.min() > 0.6 and outside.max() < 0.4
    seen = 3 * 0.02 / (2.0 / 585.0)  # about 6 px per voxel per view: many observations each
    assert inside.mean() == pytest.approx(1.0, abs=PRIOR_WEIGHT / seen + 0.05)
    # a pixel without surface, or a voxel never seen, gives the prior
    far = m.frequency(wall(3.5), K_KINECT, _pose(0.1))
    assert np.allclose(far, m.prior)


def test_file_round_trip_and_a_malformed_file(tmp_path):
    ref, holes = _patch_holes(_pose(0.0))
    m = HoleMap.build([(ref, holes, ref > 0, K_KINECT, _pose(0.0))])
    path = tmp_path / "m.holes.npz"
    m.save(path)
    back = load_hole_map(path)
    assert back.voxel == m.voxel and back.prior == m.prior
    assert np.array_equal(back.keys, m.keys) and np.array_equal(back.holes, m.holes)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    for p, words in ((bad, "not a hole map"), (tmp_path / "none.npz", "not found")):
        with pytest.raises(ParameterError, match=words) as e:
            KinectV1Params(hole_map=str(p), hole_features=("surface",), hole_coef=(0.0, 1.0))
        assert str(p) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ParameterError, match="needs hole_map"):
        KinectV1Params(hole_features=("surface",), hole_coef=(0.0, 1.0))


def test_surface_feature_puts_the_holes_where_the_map_says(tmp_path):
    views = [(*_patch_holes(_pose(x)), None, K_KINECT, _pose(x)) for x in (-0.2, 0.0, 0.25)]
    views = [(r, h, r > 0, K, T) for r, h, _, K, T in views]
    path = tmp_path / "m.holes.npz"
    HoleMap.build(views).save(path)
    only = tuple(e for e in DEPTH_EFFECTS if e != "appearance")
    p = KinectV1Params(off=only, hole_features=("surface",), hole_coef=(0.0, 1.0), hole_map=str(path),
                       hole_noise=0.0)
    ref, holes = _patch_holes(_pose(0.1))
    d = simulate(ref, K_KINECT, p, np.random.default_rng(0), T_world_cam=_pose(0.1))
    got = d == 0
    assert (got & holes).sum() / (got | holes).sum() > 0.9
    with pytest.raises(ValueError, match="pose"):
        simulate(ref, K_KINECT, p, np.random.default_rng(0))


def test_profile_finds_its_hole_map_beside_it_from_any_folder(tmp_path, monkeypatch):
    views = [(r, h, r > 0, K_KINECT, _pose(x)) for x in (-0.2, 0.0) for r, h in [_patch_holes(_pose(x))]]
    folder = tmp_path / "profiles"
    folder.mkdir()
    HoleMap.build(views).save(folder / "p.holes.npz")
    params = {"hole_features": ["surface", "depth"], "hole_coef": [-1.0, 1.0, 0.1], "hole_map": "p.holes.npz"}
    write_profile(folder / "p.json", "kinect_v1", params, {}, {})
    monkeypatch.chdir(tmp_path)  # not the profile's folder
    _, back = read_profile(folder / "p.json")
    assert back["hole_map"] == str(folder / "p.holes.npz") and back["hole_coef"] == params["hole_coef"]
    sensor = get_sensor("kinect_v1", **back)
    ref, _ = _patch_holes(_pose(0.1))
    ctx = FrameContext(K_depth=K_KINECT, T_world_cam=_pose(0.1))
    a = sensor.depth(ref, ctx, np.random.default_rng(0))
    b = simulate(ref, K_KINECT, KinectV1Params(hole_features=("surface", "depth"), hole_coef=(-1.0, 1.0, 0.1),
                                               hole_map=str(folder / "p.holes.npz")),
                 np.random.default_rng(0), T_world_cam=_pose(0.1))
    assert a.tobytes() == b.tobytes()
