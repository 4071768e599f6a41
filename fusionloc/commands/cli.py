"""The `fusionloc` command line: train, eval, report, predict, protocol, demo, study.

Errors a user can cause (`FusionlocError`; the dataset format's `SimlocError`s for missing or
corrupt files and unknown names; `OSError`) end in one message and exit status 2
(FUSIONLOC_DEBUG=1 shows the traceback); anything else is a bug and shows its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import sys
import warnings

import numpy as np

from fusionloc.errors import FusionlocError
from fusionloc.experiments import study as study_module
from simloc.errors import SimlocError
from simloc.format.lock import acquire
from simloc.format.progress import progress_mode

DEFAULTS_NOTE = "defaults are the paper's recipe"


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error: `fusionloc CMD: error: argument --flag: ...` (the usage
    is one `--help` away), exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def numeric(kind: type = int, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False, hi_open: bool = False):
    """An argparse `type=` that parses an int or a finite float and range-checks it at parse
    time: numeric(int, 1) is an integer >= 1, numeric(float, 0, 1, True, True) a number in
    (0, 1). A bad value ends in argparse's usage error (exit status 2) naming the flag, the
    value and the allowed range, e.g. "argument --epochs: expected an integer >= 1, got '0'"."""
    noun = "an integer" if kind is int else "a number"
    if lo is not None and hi is not None:
        want = f"{noun} in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    elif lo is not None:
        want = f"{noun} {'>' if lo_open else '>='} {lo:g}"
    elif hi is not None:
        want = f"{noun} {'<' if hi_open else '<='} {hi:g}"
    else:
        want = "a finite number" if kind is float else noun

    def parse(text: str):
        try:
            v = kind(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        bad = (kind is float and not math.isfinite(v)
               or lo is not None and (v < lo or lo_open and v == lo)
               or hi is not None and (v > hi or hi_open and v == hi))
        if bad:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return v

    parse.__name__ = want  # argparse's fallback message names the type by it
    return parse


POSITIVE = numeric(int, 1)
NON_NEGATIVE = numeric(int, 0)


def add_train_options(p: argparse.ArgumentParser, per_run: bool = True) -> None:
    """Options shared by `train` and `protocol`."""
    if per_run:
        p.add_argument("--data", required=True, help="scene folder in the 7-Scenes layout")
        p.add_argument("--extra-train", action="append", default=[], metavar="DIR",
                       help="extra training data in --data's world frame (repeatable), e.g. renders of its "
                            "digital twin; its manifest must name --data's world frame")
        p.add_argument("--extra-ratio", type=numeric(float, 0, 1, hi_open=True), default=None,
                       help="share of every batch drawn from --extra-train data, in [0, 1) "
                            "(default: in proportion to their frames)")
        p.add_argument("--model", default="fusionloc",
                       help="fusionloc, pointnet_pose, depth_posenet, posenet, rgbd_posenet")
        p.add_argument("--out", default=None, help="run folder (default: runs/<scene>-<model>)")
        p.add_argument("--resume", action="store_true", help="continue from RUNDIR/last.pt")
        p.add_argument("--force", action="store_true",
                       help="train over a run folder that holds a run (its run files are "
                            "removed first; nothing else in the folder is)")
        p.add_argument("--init", default=None, metavar="CKPT",
                       help="start from the weights of a checkpoint of the same model "
                            "(e.g. trained on synthetic data) and fine-tune")
    g = p.add_argument_group("optimisation")
    g.add_argument("--epochs", type=POSITIVE, default=100)
    g.add_argument("--batch-size", type=POSITIVE, default=64, help="per process under torchrun")
    g.add_argument("--lr", type=numeric(float, 0, lo_open=True), default=1e-4)
    g.add_argument("--weight-decay", type=numeric(float, 0), default=5e-4)
    g.add_argument("--lr-schedule", choices=["constant", "cosine"], default="constant")
    g.add_argument("--beta0", type=numeric(float), default=0.0, help="initial beta of the MapNet loss")
    g.add_argument("--gamma0", type=numeric(float), default=-3.0, help="initial gamma of the MapNet loss")
    g = p.add_argument_group("model")
    g.add_argument("--backbone", default="resnet34", help="resnet18, resnet34 or resnet50")
    g.add_argument("--pretrained", default="auto", metavar="auto|imagenet|PATH|none",
                   help="auto: ImageNet weights when cached or downloadable, else random "
                        "initialisation with a loud warning; imagenet: fail without them; a "
                        "torchvision state dict; or none (random initialisation, with a "
                        "warning). config.json and the reports say which was used")
    g.add_argument("--feat-dim", type=POSITIVE, default=1024, help="FC size after the ResNet")
    g.add_argument("--fusion-dim", type=POSITIVE, default=1024, help="FC size after concatenation")
    g.add_argument("--dropout", type=numeric(float, 0, 1, hi_open=True), default=0.5)
    g.add_argument("--theta-dim", type=NON_NEGATIVE, default=1024,
                   help="width of the theta MLP after PointNet's max pool (the paper's "
                        "f = theta(MAX[h(x)]); 0: none)")
    g.add_argument("--no-attention", action="store_true", help="drop the AtLoc attention block")
    g.add_argument("--point-net", choices=["paper", "small"], default="paper",
                   help="PointNet++ SA configuration: paper (SSG 512/128, 1024 global) or small "
                        "(CPU-friendly: 128/32, 512 global)")
    g.add_argument("--point-scale", type=numeric(float, 0, lo_open=True), default=None,
                   help="divide points (m) by this before PointNet++ (default 2.0)")
    g = p.add_argument_group("data")
    g.add_argument("--image-size", type=numeric(int, 8), default=224, help="square crop side, px")
    g.add_argument("--resize", type=numeric(int, 8), default=None,
                   help="shorter side before cropping (default: image-size * 256 / 224)")
    g.add_argument("--color-jitter", type=numeric(float, 0, 1), default=0.0, metavar="S",
                   help="training only: scale each colour crop's brightness, contrast and saturation by "
                        "factors drawn from [1-S, 1+S] (0: off, the paper's recipe)")
    g.add_argument("--points", type=POSITIVE, default=1024, help="pseudo-LiDAR points per frame")
    g.add_argument("--sampling", choices=["random", "fps"], default="random")
    g.add_argument("--few-points", choices=["replace", "skip"], default="replace",
                   help="frames with fewer valid points than --points: sample with replacement "
                        "and flag, or skip with a warning")
    g.add_argument("--register-depth", action="store_true",
                   help="re-project depth into the colour camera for the depth-image models "
                        "(the pseudo-LiDAR always uses the depth camera)")
    g.add_argument("--skip-bad", action="store_true",
                   help="skip missing/corrupt frames with a warning instead of failing")
    g.add_argument("--cache", action="store_true",
                   help="keep decoded, resized frames in memory (per loader worker)")
    g.add_argument("--max-train-frames", type=POSITIVE, default=None,
                   help="use an evenly spaced subset of the training frames")
    g.add_argument("--max-val-frames", type=POSITIVE, default=None,
                   help="use an evenly spaced subset of the validation frames")
    g.add_argument("--val-split", choices=["heldout", "test"], default="heldout",
                   help="the frames that select best.pt: heldout (5 blocks spread along each "
                        "training sequence, each with a gap on either side; with three or more, "
                        "the last sequence whole if it covers the scene like the others) or test "
                        "(for reproducing papers; marked in config.json, metrics.json and the "
                        "reports)")
    g.add_argument("--val-fraction", type=numeric(float, 0, 1, True, True), default=0.1,
                   help="share of each training sequence held out in spread blocks")
    g.add_argument("--val-every", type=POSITIVE, default=1, help="validate every N epochs")
    g = p.add_argument_group("run")
    g.add_argument("--device", default="cpu", help="cpu or cuda (AMP is used on CUDA)")
    g.add_argument("--workers", type=NON_NEGATIVE, default=2, help="DataLoader worker processes")
    g.add_argument("--seed", type=NON_NEGATIVE, default=0)
    g.add_argument("--threads", type=POSITIVE, default=None, help="torch CPU threads")
    g.add_argument("--no-progress", action="store_true")


def train_config_from_args(a: argparse.Namespace):
    from fusionloc.data.dataset import DataConfig
    from fusionloc.data.pointcloud import SamplingConfig
    from fusionloc.data.transforms import ImageConfig
    from fusionloc.models import ModelConfig
    from fusionloc.models.pointnet2 import PointNetConfig
    from fusionloc.training.train import TrainConfig

    point = PointNetConfig() if a.point_net == "paper" else PointNetConfig.small()
    if a.point_scale is not None:
        point.point_scale = a.point_scale
    mcfg = ModelConfig(backbone=a.backbone, pretrained=a.pretrained, feat_dim=a.feat_dim,
                       fusion_dim=a.fusion_dim, dropout=a.dropout,
                       attention=not a.no_attention, point=point, theta_dim=a.theta_dim)
    img = ImageConfig.for_size(a.image_size)
    if a.resize is not None and a.resize < a.image_size:
        raise FusionlocError(f"--resize {a.resize} is smaller than --image-size {a.image_size}: "
                             "expected a shorter side >= the crop")
    if a.resize is not None:
        img = ImageConfig(resize=a.resize, crop=a.image_size)
    img.color_jitter = getattr(a, "color_jitter", 0.0)
    dcfg = DataConfig(image=img, sampling=SamplingConfig(num_points=a.points, method=a.sampling,
                                                         policy=a.few_points),
                      register_depth=a.register_depth, skip_bad=a.skip_bad, cache=a.cache)
    return TrainConfig(
        data=getattr(a, "data", "") or "", model=getattr(a, "model", "fusionloc"),
        out=getattr(a, "out", None) or "", epochs=a.epochs, batch_size=a.batch_size, lr=a.lr,
        weight_decay=a.weight_decay, lr_schedule=a.lr_schedule, beta0=a.beta0, gamma0=a.gamma0,
        val_split=a.val_split, val_fraction=a.val_fraction, val_every=a.val_every,
        max_train_frames=a.max_train_frames, max_val_frames=a.max_val_frames, device=a.device,
        workers=a.workers, seed=a.seed, init=getattr(a, "init", None),
        resume=getattr(a, "resume", False), force=getattr(a, "force", False),
        progress=not a.no_progress,
        model_config=mcfg, data_config=dcfg,
        extra_train=list(getattr(a, "extra_train", None) or []), extra_ratio=getattr(a, "extra_ratio", None))


def cmd_train(a) -> int:
    from pathlib import Path

    from fusionloc.training.train import train

    cfg = train_config_from_args(a)
    if cfg.extra_ratio is not None:
        from fusionloc.data.extra import check_ratio_for_batch

        if not cfg.extra_train:
            raise FusionlocError("--extra-ratio needs --extra-train (it is the share of each batch drawn from "
                                 "that data)")
        check_ratio_for_batch(cfg.extra_ratio, cfg.batch_size)
    if cfg.extra_train:
        from fusionloc.data.extra import check_distinct

        check_distinct(cfg.data, cfg.extra_train)
    if not cfg.out:
        cfg.out = str(Path("runs") / f"{Path(a.data).resolve().name}-{a.model}")
    if int(os.environ.get("RANK", "0")) == 0:  # one lock per job: torchrun's ranks share the folder
        with acquire(cfg.out, "fusionloc train --out"):
            best = train(cfg)
    else:
        best = train(cfg)
    print(json.dumps({"out": cfg.out, "best": best}, indent=2))
    return 0


def _check_map_flag(a) -> None:
    if a.map and not a.refine:
        raise FusionlocError(f"--map {a.map}: only used with --refine icp (the map is what ICP aligns the depth to)")


def cmd_eval(a) -> int:
    from pathlib import Path

    from fusionloc.evaluation.evaluate import EvalConfig, evaluate
    from fusionloc.evaluation.poses_out import check_poses_out, predictions_poses, write_poses_tum

    _check_map_flag(a)
    poses_out = check_poses_out(a.poses_out)
    m = evaluate(EvalConfig(data=a.data, checkpoint=a.checkpoint, split=a.split, out=a.out,
                            device=a.device, batch_size=a.batch_size, workers=a.workers,
                            max_frames=a.max_frames, progress=not a.no_progress,
                            refine=a.refine, map=a.map, figures=not a.no_figures))
    keys = ["frames", "median_translation_m", "median_rotation_deg", "mean_translation_m",
            "mean_rotation_deg", "within_5cm_5deg", "within_10cm_10deg", "within_25cm_25deg",
            "baseline_mean_position_median_translation_m", "checkpoint_kind",
            "model_selection_on_test", "pretrained_used"]
    if a.refine:
        keys += ["refined_median_translation_m", "refined_median_rotation_deg", "refined_within_5cm_5deg",
                 "refine_converged"]
    if poses_out is not None:
        out = Path(a.out) if a.out else Path(a.checkpoint).parent / f"eval_{a.split}"
        seq, idx, T = predictions_poses(out / "predictions.csv", refined=bool(a.refine))
        write_poses_tum(poses_out, a.data, seq, idx, T)
        print(f"(poses written to {poses_out})", file=sys.stderr)
    print(json.dumps({k: m[k] for k in keys}, indent=2))
    return 0


def cmd_report(a) -> int:
    from pathlib import Path

    from fusionloc.evaluation.report import write_report

    out = a.out or (a.runs[0] if Path(a.runs[0]).is_dir() else ".")
    path = write_report(a.runs, out)
    print(path.read_text(), end="")
    print(f"(written to {path})", file=sys.stderr)
    return 0


def cmd_predict(a) -> int:
    from fusionloc.data.poses import pose_to_tq
    from fusionloc.evaluation.poses_out import check_poses_out
    from fusionloc.evaluation.predict import predict_files

    _check_map_flag(a)
    poses_out = check_poses_out(a.poses_out)
    extra = {}
    if a.refine:
        from fusionloc.evaluation.predict import predict_and_refine_files

        T_reg, r = predict_and_refine_files(a.checkpoint, a.color, a.depth, a.camera, a.device, a.refine, a.map)
        T = r.T_world_cam
        extra = {"T_world_cam_regressed": T_reg.tolist(), "refine_fitness": r.fitness,
                 "refine_converged": r.converged}
    else:
        T = predict_files(a.checkpoint, a.color, a.depth, a.camera, a.device)
    if poses_out is not None:
        _write_predicted_pose(poses_out, a, T)
    t, q = pose_to_tq(T)
    if a.json:
        print(json.dumps({"T_world_cam": T.tolist(), "t": t.tolist(), "q_wxyz": q.tolist(), **extra}))
        return 0
    if extra:
        print(f"ICP: fitness {extra['refine_fitness']:.3f}, converged: {extra['refine_converged']} "
              "(not converged: the regressed pose)")
    print("T_world_cam (camera-to-world):")
    print(np.array2string(T, precision=6, suppress_small=True))
    print("t (m):", " ".join(f"{v:.6f}" for v in t))
    print("q (w, x, y, z):", " ".join(f"{v:.6f}" for v in q))
    return 0


def _write_predicted_pose(path, a, T) -> None:
    """predict --poses-out: one TUM line, timestamped as simloc export does when the frame lies in a
    7-Scenes layout (DATASET/seq-XX/frame-XXXXXX.*), else at 0 s."""
    from fusionloc.evaluation.poses_out import colour_poses, frame_of, write_poses_tum
    from fusionloc.evaluation.predict import Predictor
    from simloc.format import read_camera_json, read_rig
    from simloc.format.tum import write_tum

    where = frame_of(a.color or a.depth)
    if a.camera:
        rig = read_camera_json(a.camera)
    elif where is not None:
        rig = read_rig(where[0])
    else:
        rig = Predictor.load(a.checkpoint, None, "cpu").rig
    if where is None:
        write_tum(path, [0.0], colour_poses(T[None], rig))
    else:
        write_poses_tum(path, where[0], [where[1]], [where[2]], T[None], rig)


def cmd_protocol(a) -> int:
    from fusionloc.experiments.protocol import run_protocol

    cfg = train_config_from_args(a)
    models = [m.strip() for m in a.models.split(",") if m.strip()]
    from fusionloc.experiments.runs import check_models

    check_models(models)  # unknown names fail before any training
    from fusionloc.data.checks import check_output_dir

    check_output_dir(a.out)
    with acquire(a.out, "fusionloc protocol --out"):
        path = run_protocol(a.root, models, cfg, a.out)
    print(path.read_text(), end="")
    return 0


def cmd_demo(a) -> int:
    from fusionloc.experiments.demo import DemoConfig, run_demo

    path = run_demo(DemoConfig(out=a.out, frames=a.frames, sequences=a.sequences,
                               width=a.width, height=a.height, epochs=a.epochs,
                               image_size=a.image_size, points=a.points,
                               train_frames=a.train_frames, seed=a.seed,
                               sensor=a.sensor, val_split=a.val_split,
                               workers=a.workers, device=a.device, models=a.models,
                               progress=not a.no_progress))
    print(path.read_text(), end="")
    return 0


def add_study_parser(sub, formatter_class) -> None:
    """Register `fusionloc study` on the fusionloc sub-command parser."""
    study_doc = study_module.__doc__.split("\n\n")[0]
    s = sub.add_parser("study", help="depth-quality study: train and evaluate models under depth conditions",
                       formatter_class=formatter_class, description=study_doc)
    s.add_argument("--data", default=None, help="a simloc dataset (its depth.ideal.png is degraded), or with --twin "
                   "a recording in the 7-Scenes layout (e.g. real frames); required unless --collect")
    s.add_argument("--twin", default=None, metavar="TWIN.ply",
                   help="a digital twin of --data fused from its training frames (simloc reconstruct): the depth of "
                        "the twin:SENSOR conditions, and with --refine the map of every condition's ICP")
    s.add_argument("--models", default="pointnet_pose,depth_posenet,fusionloc")
    s.add_argument("--depth", default=study_module.DEFAULT_DEPTH,
                   help="comma-separated conditions NAME[@NOISE][:EFFECT=off,...][:near][:profile=PATH]; a dose "
                        "axis: kinect_v1@0,0.5,1,2,4,8; with --twin: real (the depth as captured) and "
                        "twin:CONDITION (the twin's depth at each frame's pose through that sensor), e.g. "
                        "real,twin:ideal,twin:kinect_v1@2,twin:kinect_v1:profile=P.json,twin:stereo")
    s.add_argument("--labels", default="exact",
                   help="training labels: exact and/or drift:<N>cm,<M>deg (smooth drift along each training "
                        "sequence; evaluated against exact poses), e.g. exact,drift:5cm,2deg")
    s.add_argument("--reference", default=None,
                   help="depth condition the others are compared with (paired by seed) in results.md "
                        "(default: ideal, or twin:ideal when only that is given; with --collect: the study's own, "
                        "or another of its conditions)")
    s.add_argument("--refine", choices=["icp"], default=None,
                   help="also report the errors after point-to-plane ICP against a map of the training frames")
    s.add_argument("--seeds", type=numeric(int, 1), default=1,
                   help="training seeds per cell (mean and 95%% CI reported)")
    s.add_argument("--shard", default=None, metavar="I/N",
                   help="run only every N-th cell starting at the I-th (a cluster job array); then --collect")
    s.add_argument("--collect", default=None, metavar="OUT",
                   help="write results.csv/md/png of study folder OUT from its finished cells, and stop")
    s.add_argument("--out", default="runs/study")
    s.add_argument("--degrade-workers", type=numeric(int, 0), default=2,
                   help="processes making each condition's dataset")
    s.add_argument("--no-figures", action="store_true",
                   help="the cells' evaluations write no figures (results.png is written anyway)")
    add_train_options(s, per_run=False)
    s.set_defaults(_run=cmd_study)


def cmd_study(a) -> int:
    if a.collect:
        path = study_module.collect_study(a.collect, a.reference)
        print((path.parent / "results.md").read_text(), end="")
        print(f"wrote {path}, {path.parent / 'results.md'}, {path.parent / 'results.png'}")
        return 0
    if not a.data:
        raise FusionlocError("fusionloc study: --data DIR is required (or --collect OUT)")
    base = train_config_from_args(a)
    models = [m.strip() for m in a.models.split(",") if m.strip()]
    conditions = study_module.split_conditions(a.depth)
    from fusionloc.experiments.labels import parse_labels

    parse_labels(a.labels)  # before the folder is locked (and perhaps created)
    shard = study_module.parse_shard(a.shard) if a.shard else None
    # shards of one study (a job array) share its folder, each shard runs once (its own lock, taken first so
    # that a second copy is refused before it names itself in the shared lock); anything else writes it alone
    with (acquire(a.out, f"fusionloc study --shard {shard[0]}/{shard[1]}",
                  name=f".simloc.shard-{shard[0]}-of-{shard[1]}.lock") if shard else contextlib.nullcontext()), \
            acquire(a.out, "fusionloc study --out", shared=shard is not None):
        path = study_module.run_study(a.data, models, conditions, base, seeds=a.seeds, out=a.out,
                                      workers_degrade=a.degrade_workers, labels=a.labels,
                                      reference=a.reference or "ideal", refine=a.refine, shard=a.shard,
                                      twin=a.twin, figures=not a.no_figures)
    if a.shard and study_module.parse_shard(a.shard)[1] > 1:
        print(f"shard {a.shard} done; when every shard is, run: fusionloc study --collect {a.out}")
        return 0
    print((path.parent / "results.md").read_text(), end="")
    print(f"wrote {path}, {path.parent / 'results.md'}, {path.parent / 'results.png'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = _Parser(prog="fusionloc", description="Train and evaluate FusionLoc "
                                "and its baselines on datasets in the 7-Scenes layout.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    t = sub.add_parser("train", help="train a model on a scene", formatter_class=fmt,
                       description=f"Train a pose regressor ({DEFAULTS_NOTE}).")
    add_train_options(t)
    t.set_defaults(_run=cmd_train)

    e = sub.add_parser("eval", help="evaluate a checkpoint on a split", formatter_class=fmt)
    e.add_argument("--data", required=True)
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--split", default="test", choices=["train", "test", "all"])
    e.add_argument("--out", default=None, help="default: <checkpoint folder>/eval_<split>")
    e.add_argument("--device", default="cpu")
    e.add_argument("--batch-size", type=numeric(int, 1), default=32)
    e.add_argument("--workers", type=numeric(int, 0), default=2)
    e.add_argument("--max-frames", type=numeric(int, 1), default=None)
    e.add_argument("--no-progress", action="store_true")
    e.add_argument("--no-figures", action="store_true",
                   help="write metrics.json and predictions.csv only, not the three PNG figures (for sweeps)")
    e.add_argument("--refine", choices=["icp"], default=None,
                   help="refine each pose by point-to-plane ICP of the frame's depth against --map")
    e.add_argument("--map", default=None, metavar="MAP.ply",
                   help="scene mesh or point cloud for --refine (default: built from the training frames)")
    e.add_argument("--poses-out", default=None, metavar="FILE.tum",
                   help="also write the estimated poses (of the colour camera) as a TUM trajectory with the "
                        "timestamps of `simloc export --format tum`, for evo_ape against its groundtruth.txt")
    e.set_defaults(_run=cmd_eval)

    r = sub.add_parser("report", help="Table II from eval/run folders", formatter_class=fmt)
    r.add_argument("runs", nargs="+", metavar="RUN_OR_EVAL_DIR")
    r.add_argument("--out", default=None, help="folder for report.md/csv/json "
                   "(default: the first folder given)")
    r.set_defaults(_run=cmd_report)

    pr = sub.add_parser("predict", help="pose of one frame", formatter_class=fmt)
    pr.add_argument("--checkpoint", required=True)
    pr.add_argument("--color", default=None, metavar="PNG")
    pr.add_argument("--depth", default=None, metavar="PNG")
    pr.add_argument("--camera", default=None, metavar="camera.json",
                    help="default: the training data's camera stored in the checkpoint")
    pr.add_argument("--device", default="cpu")
    pr.add_argument("--json", action="store_true", help="print one JSON object")
    pr.add_argument("--refine", choices=["icp"], default=None, help="refine the pose by ICP against --map")
    pr.add_argument("--map", default=None, metavar="MAP.ply", help="scene mesh or point cloud for --refine")
    pr.add_argument("--poses-out", default=None, metavar="FILE.tum",
                    help="also write the pose (of the colour camera) as a one-line TUM trajectory, timestamped as "
                         "`simloc export --format tum` does when the frame lies in a 7-Scenes folder")
    pr.set_defaults(_run=cmd_predict)

    pc = sub.add_parser("protocol", help="train + eval every model on every scene, then report",
                        formatter_class=fmt)
    pc.add_argument("--root", required=True, help="folder of scene folders (or one scene)")
    pc.add_argument("--models", default="fusionloc,pointnet_pose,depth_posenet")
    pc.add_argument("--out", default="runs/protocol")
    add_train_options(pc, per_run=False)
    pc.set_defaults(_run=cmd_protocol)

    from fusionloc.experiments.demo import DemoConfig

    d = DemoConfig()
    dm = sub.add_parser("demo", help="the main job: render room, train three models, report",
                        formatter_class=fmt)
    dm.add_argument("--out", default=d.out)
    dm.add_argument("--frames", type=POSITIVE, default=d.frames, help="frames rendered in all")
    dm.add_argument("--sequences", type=numeric(int, 2), default=d.sequences,
                    help="one of them is the test")
    dm.add_argument("--width", type=numeric(int, 8), default=d.width)
    dm.add_argument("--height", type=numeric(int, 8), default=d.height)
    dm.add_argument("--epochs", type=POSITIVE, default=d.epochs)
    dm.add_argument("--image-size", type=numeric(int, 8), default=d.image_size)
    dm.add_argument("--points", type=POSITIVE, default=d.points)
    dm.add_argument("--train-frames", type=POSITIVE, default=d.train_frames,
                    help="evenly spaced training frames used")
    dm.add_argument("--sensor", default=d.sensor, help="simloc sensor model of the rendered depth")
    dm.add_argument("--val-split", choices=["heldout", "test"], default=d.val_split,
                    help="frames that select best.pt (test: marked in the report)")
    dm.add_argument("--models", default=d.models)
    dm.add_argument("--seed", type=NON_NEGATIVE, default=d.seed)
    dm.add_argument("--workers", type=NON_NEGATIVE, default=d.workers)
    dm.add_argument("--device", default=d.device)
    dm.add_argument("--no-progress", action="store_true")
    dm.set_defaults(_run=cmd_demo)

    add_study_parser(sub, fmt)
    return p


class _StderrHandler(logging.Handler):
    """Writes to whatever sys.stderr is at the time (tqdm-friendly, test-capture-friendly)."""

    _fusionloc_cli = True

    def emit(self, record):
        sys.stderr.write(f"fusionloc: {record.levelname.lower()}: {record.getMessage()}\n")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logger = logging.getLogger("fusionloc")
    if not any(getattr(h, "_fusionloc_cli", False) for h in logger.handlers):
        logger.addHandler(_StderrHandler())
    logger.setLevel(logging.INFO)
    warnings.formatwarning = lambda msg, cat, *a, **k: f"fusionloc: warning: {msg}\n"
    if getattr(args, "threads", None):
        import torch

        torch.set_num_threads(args.threads)
    try:
        progress_mode()  # a bad SIMLOC_PROGRESS is refused before any work
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("fusionloc: interrupted", file=sys.stderr)
        return 130
    except (FusionlocError, SimlocError, OSError) as e:
        if os.environ.get("FUSIONLOC_DEBUG"):
            raise
        msg = str(e).strip() or type(e).__name__
        print(f"fusionloc {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
