"""`--refine icp` (fusionloc.evaluation.refine): point-to-plane ICP against a scene map recovers
a perturbed pose to millimetres on a rendered room; eval's refined metrics agree with its
predictions.csv; maps from files (mesh, point cloud) and from training frames."""

from __future__ import annotations

import csv
import json
import warnings

import numpy as np
import pytest

from fusionloc.commands.cli import main
from fusionloc.data.reader import SevenScenesReader
from fusionloc.errors import ConfigError
from fusionloc.evaluation.metrics import rotation_error_deg, translation_error
from fusionloc.evaluation.refine import IcpConfig, PointMap, frame_points, refine_pose

pytest.importorskip("open3d")


def _perturb(T: np.ndarray, rng: np.random.Generator, t_m: float, r_deg: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = np.radians(r_deg)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    D = np.eye(4)
    D[:3, :3] = np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx  # Rodrigues
    d = rng.normal(size=3)
    D[:3, 3] = t_m * d / np.linalg.norm(d)
    return T @ D


def test_frame_points_round_trip():
    from simloc.format import PinholeIntrinsics

    intr = PinholeIntrinsics(100.0, 110.0, 31.5, 20.0)
    d = np.zeros((40, 64), np.float32)
    d[7, 50] = 2.0
    P = frame_points(d, intr)
    assert P.shape == (1, 3)
    u = P[0, 0] / P[0, 2] * intr.fx + intr.cx
    v = P[0, 1] / P[0, 2] * intr.fy + intr.cy
    np.testing.assert_allclose([u, v, P[0, 2]], [50, 7, 2.0])


def test_icp_recovers_a_perturbed_pose_to_millimetres(small_dataset):
    """Rendered room (ideal depth): a map from every other frame, test frames started 8 cm and
    3 degrees off end within a few millimetres of the exact pose."""
    every = SevenScenesReader(small_dataset, "all", load_color=False)
    pmap = PointMap.from_frames(every, IcpConfig(map_frames=60))
    test = SevenScenesReader(small_dataset, "test", load_color=False)
    rng = np.random.default_rng(0)
    t_err, r_err, conv = [], [], []
    for i in range(0, len(test), 4):
        fr = test.read(i)
        T0 = _perturb(fr.T_world_cam, rng, 0.08, 3.0)
        r = refine_pose(pmap, fr.depth, test.rig.depth, T0)
        conv.append(r.converged)
        t_err.append(np.linalg.norm(r.T_world_cam[:3, 3] - fr.T_world_cam[:3, 3]))
        R = r.T_world_cam[:3, :3].T @ fr.T_world_cam[:3, :3]
        r_err.append(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    assert np.mean(conv) >= 0.8, conv
    ok = np.array(conv)
    assert np.median(np.array(t_err)[ok]) < 0.003, t_err  # from 80 mm to a few mm
    assert np.median(np.array(r_err)[ok]) < 0.2, r_err
    # a frame with no depth cannot converge and keeps its initial pose
    r = refine_pose(pmap, np.zeros_like(fr.depth), test.rig.depth, T0)
    assert not r.converged and np.array_equal(r.T_world_cam, T0)


def test_success_precision_is_the_median_over_frames_within_5cm_5deg():
    from fusionloc.evaluation.refine import success_precision

    m = success_precision([0.001, 0.002, 0.3, 0.04, 0.05], [0.1, 0.2, 1.0, 6.0, 5.0])
    assert m["refined_success_median_translation_m"] == pytest.approx(0.002)  # 0.001, 0.002, 0.05 (at the bound)
    assert m["refined_success_median_rotation_deg"] == pytest.approx(0.2)
    assert success_precision([0.3], [1.0]) == {"refined_success_median_translation_m": None,
                                               "refined_success_median_rotation_deg": None}


def test_map_from_mesh_and_point_cloud_files(tmp_path):
    import open3d as o3d

    box = o3d.geometry.TriangleMesh.create_box(2.0, 3.0, 1.0)
    o3d.io.write_triangle_mesh(str(tmp_path / "box.ply"), box)
    m = PointMap.from_file(tmp_path / "box.ply", IcpConfig(map_voxel_m=0.05))
    P = np.asarray(m.cloud.points)
    # every point lies on a face of the box
    on_face = np.min(np.abs(np.concatenate([P, P - [2.0, 3.0, 1.0]], axis=1)), axis=1)
    assert len(m) > 1000 and on_face.max() < 0.03
    m.save(tmp_path / "pts.ply")
    again = PointMap.from_file(tmp_path / "pts.ply", IcpConfig(map_voxel_m=0.05))
    assert abs(len(again) - len(m)) < 0.05 * len(m)
    with pytest.raises(ConfigError, match="not found"):
        PointMap.from_file(tmp_path / "missing.ply", IcpConfig())


TINY = ["--backbone", "resnet18", "--pretrained", "none", "--feat-dim", "32", "--point-net", "small",
        "--points", "128", "--batch-size", "8", "--workers", "0", "--lr", "1e-3", "--no-progress"]


def test_eval_refine_icp_metrics_agree_with_predictions(small_dataset, tmp_path, capsys):
    run = tmp_path / "pp"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["train", "--data", str(small_dataset), "--model", "pointnet_pose", "--epochs", "1",
                     "--out", str(run), *TINY]) == 0
        ev = tmp_path / "ev"
        assert main(["eval", "--data", str(small_dataset), "--checkpoint", str(run / "last.pt"),
                     "--out", str(ev), "--refine", "icp", "--workers", "0", "--no-progress"]) == 0
    m = json.loads((ev / "metrics.json").read_text())
    for key in ("refined_median_translation_m", "refined_median_rotation_deg", "refined_within_5cm_5deg",
                "refined_within_10cm_10deg", "refined_within_25cm_25deg", "refine_converged"):
        assert key in m, key
    assert m["refine"]["init"] == "pointnet_pose" and "train split" in m["refine"]["map"]
    assert m["refine_ms_per_frame"] > 0 and m["refine_cpu_ms_per_frame"] > 0  # the ICP's own time per frame
    with open(ev / "predictions.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == m["frames"]
    col = lambda *names: np.array([[float(r[n]) for n in names] for r in rows])  # noqa: E731
    t_ref, q_ref = col("tx_refined", "ty_refined", "tz_refined"), col("qw_refined", "qx_refined", "qy_refined",
                                                                       "qz_refined")
    t_true, q_true = col("tx_true", "ty_true", "tz_true"), col("qw_true", "qx_true", "qy_true", "qz_true")
    te, re_ = translation_error(t_ref, t_true), rotation_error_deg(q_ref, q_true)
    np.testing.assert_allclose(te, col("translation_error_refined_m")[:, 0], atol=2e-6)
    assert m["refined_median_translation_m"] == pytest.approx(np.median(te), abs=2e-6)
    assert m["refined_median_rotation_deg"] == pytest.approx(np.median(re_), abs=1e-3)
    assert m["refined_within_5cm_5deg"] == pytest.approx(np.mean((te <= 0.05) & (re_ <= 5)), abs=1e-9)
    ok = (te <= 0.05) & (re_ <= 5)  # the precision where ICP succeeded
    if ok.any():
        assert m["refined_success_median_translation_m"] == pytest.approx(np.median(te[ok]), abs=2e-6)
        assert m["refined_success_median_rotation_deg"] == pytest.approx(np.median(re_[ok]), abs=1e-3)
    else:
        assert m["refined_success_median_translation_m"] is None
    conv = col("refine_converged")[:, 0].astype(bool)
    assert m["refine_converged"] == pytest.approx(conv.mean())
    # not converged: the regressed pose is kept
    t_pred = col("tx_pred", "ty_pred", "tz_pred")
    np.testing.assert_allclose(t_ref[~conv], t_pred[~conv], atol=2e-6)
    # the map built from the training frames was saved and serves as --map
    assert (ev / "icp_map.ply").is_file()
    ev2 = tmp_path / "ev2"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["eval", "--data", str(small_dataset), "--checkpoint", str(run / "last.pt"),
                     "--out", str(ev2), "--refine", "icp", "--map", str(ev / "icp_map.ply"),
                     "--workers", "0", "--no-progress", "--max-frames", "8"]) == 0
    m2 = json.loads((ev2 / "metrics.json").read_text())
    assert m2["refine"]["map"].endswith("icp_map.ply") and m2["frames"] == 8

    # predict --refine icp --map: the refined pose of one frame, and what ICP said
    frame = small_dataset / "seq-01" / "frame-000010"
    capsys.readouterr()
    assert main(["predict", "--checkpoint", str(run / "last.pt"), "--depth", f"{frame}.depth.png",
                 "--color", f"{frame}.color.png", "--refine", "icp", "--map", str(ev / "icp_map.ply"),
                 "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(got) >= {"T_world_cam", "T_world_cam_regressed", "refine_fitness", "refine_converged"}
    if not got["refine_converged"]:
        assert got["T_world_cam"] == got["T_world_cam_regressed"]
    assert main(["predict", "--checkpoint", str(run / "last.pt"), "--depth", f"{frame}.depth.png",
                 "--refine", "icp"]) == 2
    assert "needs --map" in capsys.readouterr().err
