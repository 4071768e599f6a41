"""`fusionloc eval / predict --poses-out FILE.tum`: estimated poses as TUM trajectories that evo scores
against `simloc export --format tum`'s ground truth, with the same numbers as eval's own metrics."""

from __future__ import annotations

import csv
import json
import warnings

import numpy as np
import pytest

from fusionloc.commands.cli import main
from fusionloc.data.testing import write_box_dataset
from fusionloc.evaluation.poses_out import colour_poses
from simloc.commands.cli import main as simloc_main
from simloc.format import read_rig, seven_scenes_T_color_depth
from simloc.format.tum import parse_tum
from tests.fusionloc.conftest import TINY

pytestmark = pytest.mark.usefixtures("quiet")  # tests/fusionloc/conftest.py


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("po") / "box", frames=12, seed=2)


@pytest.fixture(scope="module")
def run(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("porun") / "pp"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["train", "--data", str(scene), "--model", "pointnet_pose", "--epochs", "1",
                     "--out", str(out), *TINY]) == 0
    return out


def test_evo_ape_on_poses_out_equals_evals_errors(run, scene, tmp_path):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    poses = tmp_path / "est.tum"
    ev = tmp_path / "ev"
    assert main(["eval", "--data", str(scene), "--checkpoint", str(run / "best.pt"), "--out", str(ev),
                 "--workers", "0", "--no-progress", "--poses-out", str(poses)]) == 0
    gt = tmp_path / "gt"
    assert simloc_main(["export", "--data", str(scene), "--format", "tum", "--split", "test", "--out", str(gt),
                        "--no-progress"]) == 0
    ref = file_interface.read_tum_trajectory_file(str(gt / "groundtruth.txt"))
    est = file_interface.read_tum_trajectory_file(str(poses))
    ref, est = sync.associate_trajectories(ref, est, max_diff=1e-3)
    rows = list(csv.DictReader(open(ev / "predictions.csv")))
    assert ref.num_poses == est.num_poses == len(rows) == 12
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    ours = np.array([float(r["translation_error_m"]) for r in rows])
    np.testing.assert_allclose(np.sort(ape.error), np.sort(ours), atol=1e-5)
    m = json.loads((ev / "metrics.json").read_text())
    assert ape.get_statistic(metrics.StatisticsType.median) == pytest.approx(m["median_translation_m"], abs=1e-5)
    rot = metrics.APE(metrics.PoseRelation.rotation_angle_deg)
    rot.process_data((ref, est))
    assert np.median(rot.error) == pytest.approx(m["median_rotation_deg"], abs=1e-3)


def test_predict_poses_out_is_evals_pose_at_the_exports_timestamp(run, scene, tmp_path):
    ev = tmp_path / "ev"
    assert main(["eval", "--data", str(scene), "--checkpoint", str(run / "best.pt"), "--out", str(ev),
                 "--workers", "0", "--no-progress", "--poses-out", str(tmp_path / "all.tum")]) == 0
    t_all, T_all = parse_tum((tmp_path / "all.tum").read_text())
    stem = scene / "seq-03" / "frame-000005"
    one = tmp_path / "one.tum"
    assert main(["predict", "--checkpoint", str(run / "best.pt"), "--color", f"{stem}.color.png",
                 "--depth", f"{stem}.depth.png", "--json", "--poses-out", str(one)]) == 0
    t, T = parse_tum(one.read_text())
    assert t[0] == pytest.approx(10000 * 3 + 5 / 30.0, abs=1e-6)
    k = int(np.argmin(np.abs(t_all - t[0])))
    assert t_all[k] == pytest.approx(t[0], abs=1e-6)
    np.testing.assert_allclose(T[0], T_all[k], atol=1e-4)


def test_poses_out_is_the_colour_camera_for_an_unregistered_rig(scene):
    rig = read_rig(scene)
    rig.registered, rig.T_color_depth = False, seven_scenes_T_color_depth().tolist()
    T = np.eye(4)[None].repeat(2, 0)
    T[1, :3, 3] = [1.0, 2.0, 3.0]
    C = colour_poses(T, rig)
    # the colour camera's centre is the depth camera's centre moved by -R^T t of the extrinsic
    Tcd = seven_scenes_T_color_depth()
    np.testing.assert_allclose(C[:, :3, 3] - T[:, :3, 3], np.tile(-Tcd[:3, :3].T @ Tcd[:3, 3], (2, 1)), atol=1e-12)
    np.testing.assert_allclose(C[0] @ Tcd, T[0], atol=1e-12)


@pytest.mark.parametrize("bad", ["folder", "missing"])
def test_poses_out_refused_before_inference(run, scene, tmp_path, capsys, bad):
    target = tmp_path if bad == "folder" else tmp_path / "nope" / "p.tum"
    rc = main(["eval", "--data", str(scene), "--checkpoint", str(run / "best.pt"), "--out", str(tmp_path / "ev"),
               "--workers", "0", "--no-progress", "--poses-out", str(target)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"--poses-out {target}" in err[0]
    assert not (tmp_path / "ev").exists()
