"""`fusionloc demo`, the main job end to end on a CPU: render the `room` scene with simloc
(in a subprocess: fusionloc never imports the renderer) with Kinect-like depth (kinect_v1,
the project's default sensor), train FusionLoc, PointNet-Pose and Depth-only PoseNet at a
CPU-friendly size with best.pt selected on a held-out training sequence, evaluate best.pt and
last.pt on the test sequence and write the report with its figures. Resumable: rerunning
skips what is finished.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from fusionloc.data.checks import check_output_dir
from fusionloc.data.dataset import DataConfig
from fusionloc.data.pointcloud import SamplingConfig
from fusionloc.data.transforms import ImageConfig
from fusionloc.errors import FusionlocError
from fusionloc.evaluation.plots import plot_training_curves
from fusionloc.experiments.protocol import run_protocol
from fusionloc.experiments.runs import check_models
from fusionloc.models import ModelConfig
from fusionloc.models.pointnet2 import PointNetConfig
from fusionloc.training.train import TrainConfig
from simloc.format import atomic_write_json

log = logging.getLogger("fusionloc.experiments.demo")


@dataclass
class DemoConfig:
    """The main job's size. frames: rendered in all, over `sequences` sequences (the last is
    the test one); each sequence must be long enough to walk the whole tour of the room
    (about 750 frames at 30 fps), so training frames are an evenly spaced subset. With three
    training sequences the last one is the validation set (val_split heldout)."""

    out: str = "runs/demo"
    frames: int = 3200
    sequences: int = 4
    width: int = 160
    height: int = 120
    epochs: int = 30
    image_size: int = 64
    points: int = 512
    train_frames: int = 600
    val_frames: int = 200
    models: str = "fusionloc,pointnet_pose,depth_posenet"
    sensor: str = "kinect_v1"
    val_split: str = "heldout"
    backbone: str = "resnet18"
    lr: float = 1e-3
    batch_size: int = 32
    seed: int = 0
    workers: int = 1
    device: str = "cpu"
    progress: bool = True


def render_room(cfg: DemoConfig, data: Path) -> None:
    """simloc render in a child process (skipped when the dataset is complete)."""
    if (data / "manifest.json").is_file() and (data / "TestSplit.txt").is_file():
        sensor = rendered_sensor(data)
        if sensor != cfg.sensor:
            raise FusionlocError(
                f"{data} was rendered with sensor {sensor!r}, not {cfg.sensor!r}; delete it "
                "or use another --out")
        log.info("%s exists, not rendered again", data)
        return
    cmd = [sys.executable, "-m", "simloc", "render", "--scene", "room",
           "--frames", str(cfg.frames), "--out", str(data),
           "--sequences", str(cfg.sequences), "--test-sequences", "1",
           "--width", str(cfg.width), "--height", str(cfg.height), "--sensor", cfg.sensor,
           "--seed", str(cfg.seed), "--workers", "0"]
    if data.exists():
        cmd.append("--resume")
    log.info("rendering: %s", " ".join(cmd[1:]))
    p = subprocess.run(cmd, stderr=subprocess.PIPE, text=True)
    if p.returncode != 0:
        raise FusionlocError(f"simloc render failed ({p.returncode}): {p.stderr.strip()[-2000:]}")


def rendered_sensor(data: Path) -> str | None:
    """The sensor model named in a simloc dataset's manifest.json (None if it names none)."""
    try:
        m = json.loads((data / "manifest.json").read_text())
    except (OSError, ValueError) as e:
        raise FusionlocError(f"{data / 'manifest.json'}: cannot read ({e})") from None
    sensor = m.get("sensor") if isinstance(m, dict) else None
    return sensor.get("name") if isinstance(sensor, dict) else sensor


def demo_train_config(cfg: DemoConfig) -> TrainConfig:
    """The CPU-friendly recipe: ResNet18 at 64 px, 512 points through the small PointNet++
    with a 512-wide theta, Adam 1e-3 (higher than the paper's 1e-4, which is meant for
    ImageNet-initialised networks trained far longer), random initialisation (nothing to
    download)."""
    return TrainConfig(
        val_split=cfg.val_split,
        epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr, weight_decay=5e-4,
        max_train_frames=cfg.train_frames, max_val_frames=cfg.val_frames,
        val_every=max(1, cfg.epochs // 6), device=cfg.device, workers=cfg.workers,
        seed=cfg.seed, progress=cfg.progress,
        model_config=ModelConfig(backbone=cfg.backbone, pretrained="none", feat_dim=512,
                                 fusion_dim=512, point=PointNetConfig.small(), theta_dim=512),
        data_config=DataConfig(image=ImageConfig.for_size(cfg.image_size),
                               sampling=SamplingConfig(num_points=cfg.points), cache=True),
    )


def check_demo_config(cfg: DemoConfig) -> list[str]:
    """The models and sizes are usable and --out is writable, before anything is rendered;
    returns the model names."""
    models = [m.strip() for m in cfg.models.split(",") if m.strip()]
    check_models(models)
    if cfg.frames < cfg.sequences:
        raise FusionlocError(f"--frames {cfg.frames}: fewer frames than --sequences {cfg.sequences}")
    check_output_dir(cfg.out)
    return models


def run_demo(cfg: DemoConfig) -> Path:
    models = check_demo_config(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    data_root = out / "data"
    timings = {}
    t0 = time.time()
    render_room(cfg, data_root / "room")
    timings["render_s"] = time.time() - t0
    t1 = time.time()
    report = run_protocol(data_root, models, demo_train_config(cfg), out / "runs")
    timings["train_eval_s"] = time.time() - t1
    for m in models:
        run = out / "runs" / "room" / m
        if (run / "metrics.csv").is_file():
            plot_training_curves(run / "metrics.csv", run / "training_curves.png")
    timings["total_s"] = time.time() - t0
    atomic_write_json(out / "demo.json", {"config": asdict(cfg), "timings": timings})
    text = report.read_text()
    figs = "\n".join(
        f"- {m}: `runs/room/{m}/eval_test/trajectory_top.png`, `error_cdf.png`, "
        f"`errors_along.png`, `runs/room/{m}/training_curves.png`" for m in models)
    (out / "report.md").write_text(
        text + f"\nFigures (relative to {out}):\n{figs}\n\nWall time: render "
        f"{timings['render_s']:.0f} s, train + eval {timings['train_eval_s']:.0f} s.\n")
    return out / "report.md"
