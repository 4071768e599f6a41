"""Promises no other test covered, each checked end to end through the files fusionloc writes
and reads: predictions.csv errors agree with metrics.json (recomputed here, independently),
best.pt is the epoch the selection rule names, the pseudo-LiDAR of a dataset read from disk
lands on the walls it was made from, both loss weights are learnt, and qlog agrees with an
independent reference on both quaternion hemispheres."""

from __future__ import annotations

import csv
import json
import warnings

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from fusionloc.commands.cli import main
from fusionloc.data.dataset import DataConfig, PoseDataset
from fusionloc.data.pointcloud import SamplingConfig
from fusionloc.data.poses import PoseNormalization, qexp, qlog
from fusionloc.data.reader import SevenScenesReader
from fusionloc.data.testing import ROOM, write_box_dataset
from fusionloc.models.checkpoint import load_checkpoint
from tests.fusionloc.conftest import TINY

EPOCHS = 4


pytestmark = pytest.mark.usefixtures("quiet")  # tests/fusionloc/conftest.py


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("pr") / "box", frames=12, seed=5)


@pytest.fixture(scope="module")
def run(scene, tmp_path_factory):
    """pointnet_pose trained for EPOCHS epochs, validated on the test split each epoch, and
    best.pt evaluated on the test split (eval_test)."""
    out = tmp_path_factory.mktemp("prrun") / "pp"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["train", "--data", str(scene), "--model", "pointnet_pose", "--epochs",
                     str(EPOCHS), "--out", str(out), "--val-split", "test", *TINY]) == 0
        assert main(["eval", "--data", str(scene), "--checkpoint", str(out / "best.pt"),
                     "--out", str(out / "eval_test"), "--workers", "0", "--no-progress"]) == 0
    return out


def _rotation_matrix(q) -> np.ndarray:
    """(w, x, y, z), any norm -> 3x3, written out (not simloc.geometry, which is under test)."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def test_predictions_csv_errors_agree_with_metrics_json(run, scene):
    rows = list(csv.DictReader(open(run / "eval_test" / "predictions.csv")))
    m = json.loads((run / "eval_test" / "metrics.json").read_text())
    assert len(rows) == m["frames"] == 12
    t_err, r_err = [], []
    for row in rows:
        # the true pose is the pose file's, read here with numpy (a round trip through files)
        T = np.loadtxt(scene / f"{row['frame']}.pose.txt")
        t_true = np.array([float(row[k]) for k in ("tx_true", "ty_true", "tz_true")])
        q_true = [float(row[k]) for k in ("qw_true", "qx_true", "qy_true", "qz_true")]
        np.testing.assert_allclose(t_true, T[:3, 3], atol=2e-6)
        np.testing.assert_allclose(_rotation_matrix(q_true), T[:3, :3], atol=2e-5)
        t_pred = np.array([float(row[k]) for k in ("tx_pred", "ty_pred", "tz_pred")])
        R_pred = _rotation_matrix([float(row[k]) for k in ("qw_pred", "qx_pred", "qy_pred", "qz_pred")])
        t_err.append(np.linalg.norm(t_pred - T[:3, 3]))
        r_err.append(_angle_deg(R_pred.T @ T[:3, :3]))
        assert float(row["translation_error_m"]) == pytest.approx(t_err[-1], abs=1e-5)
        assert float(row["rotation_error_deg"]) == pytest.approx(r_err[-1], abs=2e-3)
    t_err, r_err = np.array(t_err), np.array(r_err)
    assert m["median_translation_m"] == pytest.approx(np.median(t_err), abs=1e-5)
    assert m["median_rotation_deg"] == pytest.approx(np.median(r_err), abs=2e-3)
    assert m["mean_translation_m"] == pytest.approx(t_err.mean(), abs=1e-5)
    assert m["mean_rotation_deg"] == pytest.approx(r_err.mean(), abs=2e-3)
    for key, (tm, deg) in {"within_25cm_25deg": (0.25, 25), "within_10cm_10deg": (0.10, 10)}.items():
        assert m[key] == pytest.approx(np.mean((t_err <= tm) & (r_err <= deg)))
    # the baseline: always the mean training position, from the training pose files
    train_t = SevenScenesReader(scene, "train").poses[:, :3, 3].mean(0)
    true_t = np.array([[float(r[k]) for k in ("tx_true", "ty_true", "tz_true")] for r in rows])
    assert m["baseline_mean_position_median_translation_m"] == pytest.approx(
        np.median(np.linalg.norm(true_t - train_t, axis=1)), abs=1e-5)


def test_best_pt_is_the_epoch_the_selection_rule_names(run):
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    assert [int(r["epoch"]) for r in rows] == list(range(1, EPOCHS + 1))
    # the rule: lowest validation median translation, ties broken by median rotation
    key = [(float(r["val_median_translation_m"]), float(r["val_median_rotation_deg"])) for r in rows]
    chosen = min(range(len(key)), key=lambda i: key[i])
    best = json.loads((run / "best.json").read_text())
    assert best["epoch"] == chosen + 1
    assert best["median_translation_m"] == pytest.approx(key[chosen][0])
    ck = load_checkpoint(run / "best.pt")
    assert ck["epoch"] + 1 == chosen + 1
    # best.pt holds that epoch's weights: evaluating it gives that epoch's validation errors
    m = json.loads((run / "eval_test" / "metrics.json").read_text())
    assert m["epoch"] == chosen + 1
    assert m["median_translation_m"] == pytest.approx(key[chosen][0], rel=1e-4)
    assert m["median_rotation_deg"] == pytest.approx(key[chosen][1], rel=1e-4)
    last = load_checkpoint(run / "last.pt")
    assert last["epoch"] + 1 == EPOCHS
    if chosen + 1 != EPOCHS:  # then last.pt and best.pt are different weights
        assert any(not torch.equal(last["state_dict"][k], ck["state_dict"][k]) for k in ck["state_dict"])


def test_pseudo_lidar_read_from_files_lands_on_the_walls(scene):
    """camera.json, depth PNG (mm) and pose file read back: every sampled point of every frame,
    taken to the world with its pose, lies on one of the box room's six walls."""
    reader = SevenScenesReader(scene, "all")
    cfg = DataConfig(sampling=SamplingConfig(num_points=256))
    ds = PoseDataset(reader, ("points",), cfg, PoseNormalization(), train=False)
    sx, sy, sz = ROOM
    for i in range(0, len(ds), 5):
        pts = ds[i]["points"].numpy().astype(np.float64)
        T = reader.poses[i]
        pw = pts @ T[:3, :3].T + T[:3, 3]
        dist = np.min(np.abs(np.stack([pw[:, 0], sx - pw[:, 0], pw[:, 1], sy - pw[:, 1],
                                       pw[:, 2], sz - pw[:, 2]])), axis=0)
        assert dist.max() < 2e-3, (i, dist.max())  # 1 mm depth quantisation, and margin
        assert (pw > -2e-3).all() and (pw < np.array(ROOM) + 2e-3).all()


def test_both_loss_weights_are_learnt(run):
    """MapNet's beta (translation) and gamma (rotation) move from their initial values during
    training (each moves only when its term of the loss has a gradient), and last.pt stores the
    values of the last epoch's row of metrics.csv."""
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    beta = np.array([float(r["beta"]) for r in rows])
    gamma = np.array([float(r["gamma"]) for r in rows])
    assert np.all(np.abs(beta - 0.0) > 1e-4) and np.all(np.abs(gamma - (-3.0)) > 1e-4), (beta, gamma)
    assert len(set(np.round(gamma, 8))) == EPOCHS  # gamma changes every epoch
    last = load_checkpoint(run / "last.pt")
    assert last["loss_state"]["beta"].item() == pytest.approx(beta[-1], abs=1e-6)
    assert last["loss_state"]["gamma"].item() == pytest.approx(gamma[-1], abs=1e-6)


def test_qlog_agrees_with_rotation_vectors_on_both_hemispheres():
    """|log q| is half the rotation angle: qlog(q) = rotvec / 2, for q and for -q alike."""
    rng = np.random.default_rng(7)
    q = rng.normal(size=(300, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    assert (q[:, 0] < 0).sum() > 100  # both hemispheres are tried
    half_rotvec = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_rotvec() / 2
    for sign in (1.0, -1.0):
        np.testing.assert_allclose(qlog(sign * q), half_rotvec, atol=1e-9)
        np.testing.assert_allclose(qlog(torch.tensor(sign * q)).numpy(), half_rotvec, atol=1e-9)
    assert np.linalg.norm(qlog(q), axis=1).max() <= np.pi / 2 + 1e-12
    back = qexp(qlog(q))
    np.testing.assert_allclose(np.abs((back * q).sum(1)), 1.0, atol=1e-9)
