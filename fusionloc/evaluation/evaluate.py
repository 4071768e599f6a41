"""`fusionloc eval`: run a checkpoint over a split and write predictions.csv, metrics.json
and the figures (error CDFs, top view of trajectories, errors along the sequence).

Everything needed to rebuild the model comes from the checkpoint; the data pipeline runs
in test mode (centre crop, point sampling seeded as in `fusionloc predict`).
"""

from __future__ import annotations

import csv
import io
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusionloc.data.checks import check_output_dir, naming_path
from fusionloc.data.dataset import PoseDataset
from fusionloc.data.reader import SevenScenesReader
from fusionloc.evaluation.inference import predict_dataset, resolve_device
from fusionloc.evaluation.metrics import summarize_errors, translation_error
from fusionloc.evaluation.plots import plot_error_cdf, plot_errors_along, plot_trajectories
from fusionloc.evaluation.refine import IcpConfig, PointMap, check_map_world_frame, refine_eval
from fusionloc.models.checkpoint import configs_from_checkpoint, load_checkpoint, model_from_checkpoint
from simloc.format import atomic_write_json, atomic_write_text, world_frame_of

log = logging.getLogger("fusionloc.evaluation")

PRED_COLUMNS = ["frame", "sequence", "index",
                "tx_pred", "ty_pred", "tz_pred", "qw_pred", "qx_pred", "qy_pred", "qz_pred",
                "tx_true", "ty_true", "tz_true", "qw_true", "qx_true", "qy_true", "qz_true",
                "translation_error_m", "rotation_error_deg"]


@dataclass
class EvalConfig:
    data: str
    checkpoint: str
    split: str = "test"
    out: str | None = None
    device: str = "cpu"
    batch_size: int = 32
    workers: int = 2
    max_frames: int | None = None
    progress: bool = True
    refine: str | None = None  # "icp": refine each pose against a map (fusionloc.evaluation.refine)
    map: str | None = None  # the map for --refine (mesh or point cloud); None: built from training frames
    figures: bool = True  # error_cdf.png, trajectory_top.png, errors_along.png (about 0.7 s of matplotlib)


def dataset_info(root: Path) -> dict:
    """Scene name and whether the data is synthetic (simloc writes a manifest.json)."""
    import json

    manifest = root / "manifest.json"
    info = {"path": str(root.resolve()), "scene": root.name, "synthetic": manifest.is_file()}
    if manifest.is_file():
        try:
            m = json.loads(manifest.read_text())
            info["scene"] = str(m.get("scene", root.name))
            info["sensor"] = m.get("sensor", {}).get("name")
        except (OSError, ValueError):
            pass
    return info


def selection_info(ckpt: dict, path: str) -> dict:
    """How the checkpoint was chosen and initialised, for metrics.json and the reports:
    checkpoint_kind (best / last / the file's stem), val_split, model_selection_on_test,
    pretrained_used (checkpoints written before these were recorded: 'unknown'), and the extra
    training data (`--extra-train`: extra_data, a list of {path, frames, world_frame, twin}, empty
    without it, and extra_ratio_used)."""
    tc = ckpt.get("train_config") or {}
    val_split = tc.get("val_split", "unknown")
    return {"checkpoint_kind": Path(path).stem, "val_split": val_split,
            "model_selection_on_test": val_split == "test" and not tc.get("test_split_is_validation", False),
            "validation": ckpt.get("validation"),
            "pretrained_used": ckpt.get("pretrained_used", "unknown"),
            "extra_data": ckpt.get("extra_data") or [],
            "extra_ratio_used": ckpt.get("extra_ratio_used")}


def evaluate(cfg: EvalConfig) -> dict:
    """Evaluate and write the files; returns the metrics dict (as in metrics.json)."""
    ckpt = load_checkpoint(cfg.checkpoint)
    model = model_from_checkpoint(ckpt, cfg.checkpoint)
    device = resolve_device(cfg.device)
    model.to(device)
    dcfg, norm = configs_from_checkpoint(ckpt, cfg.checkpoint)
    dcfg.cache = False
    root = Path(cfg.data)
    reader = SevenScenesReader(root, cfg.split, skip_bad=dcfg.skip_bad, max_frames=cfg.max_frames)
    frames = check_world_frame(ckpt, cfg.checkpoint, root)
    # the map and the output folder must be usable before the (long) inference, not after it
    pmap = None
    if cfg.refine and cfg.map:
        check_map_world_frame(cfg.map, root)
        pmap = PointMap.from_file(cfg.map, IcpConfig())
    out = check_output_dir(Path(cfg.out) if cfg.out
                           else Path(cfg.checkpoint).parent / f"eval_{cfg.split}")
    created = not out.exists()
    try:
        return _evaluate_into(out, cfg, ckpt, model, device, dcfg, norm, root, reader, pmap, frames)
    except BaseException:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # a failed evaluation leaves no empty folder behind
        raise


def check_world_frame(ckpt: dict, path: str, root: Path) -> dict:
    """Warn when the checkpoint was trained in another world frame than --data's (its poses then
    mean other places: the errors say nothing of localisation). Returns the two frames (None when
    the checkpoint predates the record and its training data is gone)."""
    train_wf = ckpt.get("world_frame")
    if train_wf is None:  # checkpoints before the record: the training data's, if it is still there
        data = (ckpt.get("train_config") or {}).get("data")
        train_wf = world_frame_of(data) if data and Path(data).is_dir() else None
    data_wf = world_frame_of(root)
    if train_wf is not None and train_wf != data_wf:
        log.warning("%s was trained in world frame %r, but --data %s is in %r (another scene or world frame): "
                    "its poses are not comparable, so the errors measure no localisation", path, train_wf, root,
                    data_wf)
    return {"train_world_frame": train_wf, "data_world_frame": data_wf,
            "world_frame_mismatch": train_wf is not None and train_wf != data_wf}


def _evaluate_into(out: Path, cfg: EvalConfig, ckpt: dict, model, device, dcfg, norm, root: Path, reader,
                   pmap, frames: dict) -> dict:
    ds = PoseDataset(reader, model.inputs, dcfg, norm, train=False, seed=int(ckpt.get("seed", 0)))
    res = predict_dataset(model, ds, device, cfg.batch_size, cfg.workers, cfg.progress,
                          desc=f"eval {ckpt['model']}")
    out.mkdir(parents=True, exist_ok=True)

    refs = [reader.frames[i] for i in res["index"]]
    extra_cols, extra_rows, extra_metrics = [], [[] for _ in refs], {}
    if cfg.refine:
        extra_cols, extra_rows, extra_metrics = refine_eval(cfg.refine, cfg.map, root, reader, res, out,
                                                            ckpt["model"], cfg.progress, pmap=pmap)
    seqs = np.array([r.sequence for r in refs])
    fidx = np.array([r.index for r in refs])
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(PRED_COLUMNS + extra_cols)
    for k, ref in enumerate(refs):
        w.writerow([ref.name, ref.sequence, ref.index,
                    *(f"{v:.6f}" for v in res["t_pred"][k]), *(f"{v:.6f}" for v in res["q_pred"][k]),
                    *(f"{v:.6f}" for v in res["t_true"][k]), *(f"{v:.6f}" for v in res["q_true"][k]),
                    f"{res['t_err_m'][k]:.6f}", f"{res['r_err_deg'][k]:.4f}", *extra_rows[k]])
    with naming_path(out / "predictions.csv"):
        atomic_write_text(out / "predictions.csv", buf.getvalue())

    metrics = summarize_errors(res["t_err_m"], res["r_err_deg"])
    metrics.update(selection_info(ckpt, cfg.checkpoint))
    baseline = translation_error(res["t_true"], np.tile(np.asarray(norm.mean), (len(refs), 1)))
    metrics.update({
        "baseline_mean_position_median_translation_m": float(np.median(baseline)),
        "model": ckpt["model"],
        "checkpoint": str(Path(cfg.checkpoint).resolve()),
        "epoch": int(ckpt.get("epoch", -1)) + 1,
        "split": cfg.split,
        "dataset": dataset_info(root),
        "model_config": ckpt["model_config"],
        **frames,
        **extra_metrics,
    })
    with naming_path(out / "metrics.json"):
        atomic_write_json(out / "metrics.json", metrics)
    if not cfg.figures:
        return metrics
    title = f"{ckpt['model']} on {metrics['dataset']['scene']} ({cfg.split})"
    with naming_path(out, "write the figures into"):
        plot_error_cdf(res["t_err_m"], res["r_err_deg"], out / "error_cdf.png", title)
        plot_trajectories(res["t_true"], res["t_pred"], seqs, out / "trajectory_top.png", title)
        plot_errors_along(res["t_err_m"], res["r_err_deg"], seqs, fidx, out / "errors_along.png", title)
    return metrics
