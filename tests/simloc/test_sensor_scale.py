"""Sensor models at their physical scale whatever the output size (simloc.sensors.scale).

At 160x120 a kinect_v1 frame must look like a native 640x480 Kinect frame of the same view,
downsampled: same hole fraction, same hole share near depth edges, the same right dead band
and the same noise at 2 m, within 15 %.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from simloc.errors import ParameterError
from simloc.format import read_depth_png
from simloc.sensors import get_sensor
from simloc.sensors.base import FrameContext, frame_rng
from simloc.sensors.scale import SensorScale, block_median_valid, sensor_scale
from simloc.sensors.synthetic import K_KINECT, room_view, tilted_plane
from tests.conftest import run_cli

W, H = 160, 120
K160 = np.array([[585.0 / 4, 0, W / 2], [0, 585.0 / 4, H / 2], [0, 0, 1.0]])
SCALE = SensorScale(W, H, 4)


def _median_reference(d: np.ndarray, k: int) -> np.ndarray:
    """Plain loops: the lower median of each block's valid samples if >= half are valid."""
    out = np.zeros((d.shape[0] // k, d.shape[1] // k), np.float32)
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            v = np.sort(d[i * k:(i + 1) * k, j * k:(j + 1) * k].ravel())
            v = v[v > 0]
            if 2 * v.size >= k * k:
                out[i, j] = v[(v.size - 1) // 2]
    return out


def test_block_median_matches_a_plain_loop_and_never_averages_across_an_edge():
    rng = np.random.default_rng(0)
    for k in (2, 3, 4):
        d = rng.choice([0.0, 1.0, 3.0], size=(6 * k, 5 * k), p=[0.3, 0.4, 0.3]).astype(np.float32)
        d += rng.normal(0, 0.01, d.shape).astype(np.float32) * (d > 0)
        got = block_median_valid(d, k)
        np.testing.assert_array_equal(got, _median_reference(d, k))
        # every output is a sample of its block (never a mean of a near and a far surface)
        for i, j in zip(*np.nonzero(got)):
            assert got[i, j] in d[i * k:(i + 1) * k, j * k:(j + 1) * k]


def test_scale_plan_and_native_intrinsics():
    kin = get_sensor("kinect_v1")
    assert sensor_scale(kin, 160, 120).factor == 4
    assert sensor_scale(kin, 320, 240).factor == 2
    assert sensor_scale(kin, 640, 480).factor == 1 and sensor_scale(kin, 1280, 960).factor == 1
    assert sensor_scale(get_sensor("ideal"), 160, 120).factor == 1  # resolution-free
    assert sensor_scale(get_sensor("kinect_v1", resample="off"), 160, 120).factor == 1
    with pytest.raises(ParameterError, match="resample"):
        get_sensor("kinect_v1", resample="bilinear")
    # native pixel (4v+2, 4u+2) sees the ray of output pixel (v, u) (pixel i spans [i, i+1])
    Kn = SCALE.native_K(K160)
    u = np.array([0, 17, 159])
    ray_out = (u + 0.5 - K160[0, 2]) / K160[0, 0]
    ray_nat = (4 * u + 2 + 0.5 - Kn[0, 2]) / Kn[0, 0]
    np.testing.assert_allclose(ray_nat, ray_out)
    np.testing.assert_allclose(SensorScale(100, 80, 3).native_K(K160)[0, 2], 3 * K160[0, 2])
    d = np.arange(12, dtype=np.float32).reshape(3, 4)
    sc = SensorScale(4, 3, 2)
    np.testing.assert_array_equal(sc.pick(sc.to_native(d)), d)  # replicate, then pick: identity


def frame_stats(depth: np.ndarray, ideal: np.ndarray) -> dict:
    """Output-resolution statistics of a sensor frame against its ideal depth (same size)."""
    w = depth.shape[1]
    dead = 0
    while dead < w and not depth[:, w - 1 - dead].any():
        dead += 1
    inner = np.zeros_like(ideal, bool)
    inner[:, : w - 3] = True  # the dead band is measured on its own
    jump = np.zeros_like(ideal, bool)
    dz_u = np.abs(np.diff(ideal, axis=1)) > 0.05
    dz_v = np.abs(np.diff(ideal, axis=0)) > 0.05
    jump[:, 1:] |= dz_u
    jump[:, :-1] |= dz_u
    jump[1:] |= dz_v
    jump[:-1] |= dz_v
    near = np.zeros_like(jump)  # within one output pixel of an ideal depth jump
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            near |= np.roll(np.roll(jump, dv, 0), du, 1)
    seen = (ideal > 0) & inner
    holes = depth == 0
    return {"hole_fraction": float(holes[seen].mean()),
            "edge_hole_share": float(holes[seen & near].mean()),
            "dead_columns": dead}


def noise_at_2m(depth: np.ndarray, ideal: np.ndarray) -> float:
    err = (depth - ideal)[(depth > 0) & (np.abs(ideal - 2.0) < 0.15)]
    err = err[np.abs(err) < 0.1]
    return float(err.std())


def _kinect_frames(path: str, n: int = 6):
    """(stats, noise) averaged over n seeds for one way of making a 160x120 Kinect frame."""
    kin = get_sensor("kinect_v1", off=["grazing"], resample="off")  # the bare model, per path
    ideal160 = room_view(K160, H, W)
    wall160 = tilted_plane(2.0, 30.0, K160, H, W)
    stats, noise = [], []
    for seed in range(n):
        def run(ideal_native, K, seed=seed):
            return kin.depth(ideal_native, FrameContext(K_depth=K), frame_rng(seed, 1, 0))

        if path == "native640":  # a native Kinect frame, then downsampled
            d, wl = run(room_view(K_KINECT), K_KINECT), run(tilted_plane(2.0, 30.0), K_KINECT)
            d, wl = SCALE.pick(d), SCALE.pick(wl)
            ref, ref_wall = SCALE.pick(room_view(K_KINECT)), SCALE.pick(tilted_plane(2.0, 30.0))
        else:
            ref, ref_wall = ideal160, wall160
            if path == "render":  # simloc render: the ideal view drawn on the native grid
                Kn = SCALE.native_K(K160)
                d = SCALE.pick(run(room_view(Kn), Kn))
                wl = SCALE.pick(run(tilted_plane(2.0, 30.0, Kn), Kn))
            elif path == "degrade":  # simloc degrade: the 160x120 ideal depth replicated
                Kn = SCALE.native_K(K160)
                d = SCALE.pick(run(SCALE.to_native(ideal160), Kn))
                wl = SCALE.pick(run(SCALE.to_native(wall160), Kn))
            else:  # "output": the model applied to 160x120 pixels (before this change)
                d, wl = run(ideal160, K160), run(wall160, K160)
        stats.append(frame_stats(d, ref))
        noise.append(noise_at_2m(wl, ref_wall))
    out = {k: float(np.mean([s[k] for s in stats])) for k in stats[0]}
    out["noise_2m"] = float(np.mean(noise))
    return out


def _rel(a: dict, b: dict) -> dict:
    return {k: abs(a[k] - b[k]) / b[k] for k in b}


def test_kinect_at_160x120_matches_a_native_frame_downsampled():
    ref = _kinect_frames("native640")
    assert ref["dead_columns"] == 2  # 8 native columns
    for path in ("render", "degrade"):
        rel = _rel(_kinect_frames(path), ref)
        assert max(rel.values()) < 0.15, (path, rel)
    # the test tells the difference: the model run on 160x120 pixels misses it
    rel = _rel(_kinect_frames("output"), ref)
    assert rel["dead_columns"] > 1.0 and rel["edge_hole_share"] > 0.15, rel


def test_simloc_sensor_scale_end_to_end():
    """get_sensor's default path (what render and degrade call) equals the explicit steps."""
    kin = get_sensor("kinect_v1")
    sc = sensor_scale(kin, W, H)
    Kn = sc.native_K(K160)
    ideal = room_view(Kn)
    a = sc.depth_to_output(kin.depth(ideal, FrameContext(K_depth=Kn), frame_rng(3, 1, 0)))
    b = SCALE.pick(get_sensor("kinect_v1", resample="off").depth(ideal, FrameContext(K_depth=Kn),
                                                                 frame_rng(3, 1, 0)))
    np.testing.assert_array_equal(a, b)
    med = SensorScale(W, H, 4, "median").depth_to_output(ideal)
    close = np.abs(med - room_view(K160, H, W)) < 0.05  # off only where a block straddles an edge
    assert med.shape == (H, W) and close.mean() > 0.97


@pytest.mark.slow
def test_render_at_160_draws_the_native_grid_and_records_it(tmp_path):
    small = ["--scene", "room", "--frames", 8, "--sequences", 2, "--test-sequences", 1, "--no-progress",
             "--workers", 1, "--width", W, "--height", H]
    run_cli("render", *small, "--sensor", "ideal", "--out", tmp_path / "ideal")
    run_cli("render", *small, "--sensor", "kinect_v1", "--out", tmp_path / "kin")
    m = json.loads((tmp_path / "kin" / "manifest.json").read_text())
    assert m["sensor"]["resolution"] == {"native_size": [640, 480], "factor": 4, "model_size": [640, 480],
                                         "output_size": [W, H], "depth_resample": "nearest",
                                         "color_resample": "area"}
    frames = sorted((tmp_path / "kin").glob("seq-*/frame-*.depth.ideal.png"))
    assert len(frames) == 8
    for f in frames:
        a = read_depth_png(f)  # picked from the native render
        b = read_depth_png(tmp_path / "ideal" / f.relative_to(tmp_path / "kin"))  # drawn at 160x120
        assert a.shape == (H, W) and (np.abs(a - b) > 0.01).mean() < 1e-3
        d = read_depth_png(str(f).replace(".depth.ideal.png", ".depth.png"))
        assert (d[:, -2:] == 0).all() and d[:, :-3].any()
