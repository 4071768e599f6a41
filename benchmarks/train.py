"""Training throughput on the CPU: samples/s of one training step (forward, backward, Adam)
for each model at 224 px (paper) and at a CPU-friendly size, the data loader's own
samples/s, FusionLoc's step time relative to ResNet34 alone, and predict latency at batch 1.

    .venv/bin/python benchmarks/train.py [--data SCENE] [--batch 16] [--steps 5] [--quick]

Step times are medians over --steps steps; FusionLoc's ratio to its ResNet alone is the median
over --steps pairs of steps run back to back.

Without --data a small box-room scene with analytic depth is written to a temporary folder
(640x480 frames, so decoding costs what it costs on 7-Scenes).
"""
# ruff: noqa: E402

from __future__ import annotations

import os

# passive OpenMP waiting, set before torch loads (see fusionloc/__init__.py)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from fusionloc.data.dataset import DataConfig, PoseDataset, worker_init
from fusionloc.data.pointcloud import SamplingConfig
from fusionloc.data.poses import PoseNormalization
from fusionloc.data.reader import SevenScenesReader
from fusionloc.data.testing import write_box_dataset
from fusionloc.data.transforms import ImageConfig
from fusionloc.models import ModelConfig, build_model
from fusionloc.models.backbones import ResNetTrunk
from fusionloc.models.losses import MapNetLoss
from fusionloc.models.pointnet2 import PointNetConfig

warnings.simplefilter("ignore")


def fake_batch(B, S, N):
    return {"image": torch.randn(B, 3, S, S), "depth_image": torch.randn(B, 3, S, S),
            "points": torch.rand(B, N, 3) * torch.tensor([3.0, 2.0, 4.0])}


def make_step(model: torch.nn.Module, batch: dict, trunk_only: bool = False):
    """A closure running one training step (forward, backward, Adam) of `model` on `batch`."""
    crit = MapNetLoss()
    opt = torch.optim.Adam(list(model.parameters()) + list(crit.parameters()), lr=1e-4)
    model.train()
    B = next(iter(batch.values())).shape[0]
    target = torch.zeros(B, 6)

    def one():
        opt.zero_grad()
        y = model(batch["image"]) if trunk_only else model(batch)
        loss = y.square().mean() if trunk_only else crit(y, target)
        loss.backward()
        opt.step()

    one()  # warm-up
    return one


def timed(fn) -> tuple[float, float]:
    """(wall seconds, CPU seconds summed over threads) of one call. The CPU time is the
    steadier figure on a shared machine (with passive OpenMP waiting)."""
    t, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t, time.process_time() - c


def step_rate(model: torch.nn.Module, batch: dict, steps: int, trunk_only: bool = False
              ) -> tuple[float, float]:
    """(samples/s wall clock, CPU seconds per sample), from the median of `steps` steps."""
    one = make_step(model, batch, trunk_only)
    B = next(iter(batch.values())).shape[0]
    wall, cpu = np.median(np.array([timed(one) for _ in range(steps)]), axis=0)
    return B / wall, cpu / B


def paired_ratio(a: torch.nn.Module, b: torch.nn.Module, batch: dict, steps: int
                 ) -> tuple[float, float]:
    """Median over `steps` of (step time of model a) / (step time of b alone, trunk only),
    the two steps run back to back each time so that both see the same machine load.
    Returns (wall-clock ratio, CPU-time ratio)."""
    step_a, step_b = make_step(a, batch), make_step(b, batch, trunk_only=True)
    ratios = []
    for _ in range(steps):
        (wa, ca), (wb, cb) = timed(step_a), timed(step_b)
        ratios.append((wa / wb, ca / cb))
    return tuple(float(x) for x in np.median(np.array(ratios), axis=0))


def step_flops(model: torch.nn.Module, batch: dict, trunk_only: bool = False) -> float:
    """Floating-point operations (matrix products and convolutions, as torch's FlopCounterMode
    counts them) of one forward + backward pass."""
    from torch.utils.flop_counter import FlopCounterMode

    model.train()
    with FlopCounterMode(display=False) as counter:
        y = model(batch["image"]) if trunk_only else model(batch)
        y.square().mean().backward()
    return float(counter.get_total_flops())


def predict_latency(model, cfg: ModelConfig, S: int, N: int, repeat: int = 5) -> float:
    """Seconds per `Predictor.predict` call on a 640x480 box-room frame read from PNG files."""
    from fusionloc.data.testing import render_box_frame, tour_poses
    from fusionloc.evaluation.predict import Predictor
    from fusionloc.models.checkpoint import save_checkpoint
    from simloc import format as ss
    rig = ss.CameraRig()
    dcfg = DataConfig(image=ImageConfig.for_size(S), sampling=SamplingConfig(num_points=N))
    with tempfile.TemporaryDirectory() as tmp:
        ck = Path(tmp) / "m.pt"
        save_checkpoint(ck, {"model": "fusionloc", "model_config": cfg.to_dict(),
                             "data_config": dcfg.to_dict(),
                             "normalization": PoseNormalization().to_dict(),
                             "rig": rig.to_json(), "state_dict": model.state_dict()})
        pred = Predictor.load(ck)
        T = tour_poses(1, np.random.default_rng(0))[0]
        color, depth = render_box_frame(T, rig.depth, rig.width, rig.height)
        ss.write_color_png(Path(tmp) / "c.png", color)
        ss.write_depth_png(Path(tmp) / "d.png", depth)

        def one():
            pred.predict(ss.read_color(Path(tmp) / "c.png"), ss.read_depth_png(Path(tmp) / "d.png"))

        one()
        t = time.perf_counter()
        for _ in range(repeat):
            one()
        return (time.perf_counter() - t) / repeat


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", default=None)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="CPU-friendly size only")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {a.batch}")
    configs = [("cpu-friendly: resnet18, 64 px, 512 points, small PointNet++", 64, 512,
                ModelConfig(backbone="resnet18", pretrained="none", feat_dim=512, fusion_dim=512,
                            theta_dim=512, point=PointNetConfig.small()))]
    if not a.quick:
        configs.insert(0, ("paper: resnet34, 224 px, 1024 points, SSG PointNet++", 224, 1024,
                           ModelConfig(pretrained="none")))
    for title, S, N, cfg in configs:
        print(f"\n### {title}\n\n| model | training samples/s (wall) | CPU ms per sample |"
              "\n|---|---|---|")
        batch = fake_batch(a.batch, S, N)
        rates = {}
        for name in ["fusionloc", "pointnet_pose", "depth_posenet", "posenet", "rgbd_posenet"]:
            rates[name] = step_rate(build_model(name, cfg), batch, a.steps)
            print(f"| {name} | {rates[name][0]:.1f} | {rates[name][1] * 1000:.0f} |")
        trunk = torch.nn.Sequential(ResNetTrunk(cfg.backbone, "none"))
        rates["trunk"] = step_rate(trunk, batch, a.steps, trunk_only=True)
        print(f"| {cfg.backbone} alone (no head) | {rates['trunk'][0]:.1f} | "
              f"{rates['trunk'][1] * 1000:.0f} |")
        r_wall, r_cpu = paired_ratio(build_model("fusionloc", cfg), trunk, batch, a.steps)
        print(f"\nFusionLoc step time / {cfg.backbone} alone (median of {a.steps} back-to-back pairs): "
              f"{r_wall:.2f}x wall clock, {r_cpu:.2f}x CPU time (+{(r_cpu - 1) * 100:.0f} %)")
        f_fl = step_flops(build_model("fusionloc", cfg), batch)
        f_trunk = step_flops(trunk, batch, trunk_only=True)
        print(f"FLOPs of forward + backward (matmul, conv): FusionLoc {f_fl / 1e9:.1f} G, "
              f"{cfg.backbone} alone {f_trunk / 1e9:.1f} G, ratio {f_fl / f_trunk:.2f}x (the step-time "
              "ratio if every FLOP ran equally fast and nothing else cost time)")
        m = build_model("fusionloc", cfg).eval()
        one = fake_batch(1, S, N)
        with torch.no_grad():
            m(one)
            t = time.perf_counter()
            for _ in range(5):
                m(one)
        print(f"FusionLoc network forward at batch 1: {(time.perf_counter() - t) / 5 * 1000:.1f} ms")
        print(f"fusionloc predict, one 640x480 frame end to end (decode, back-project, "
              f"sample, forward): {predict_latency(m, cfg, S, N) * 1000:.1f} ms")

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(a.data) if a.data else write_box_dataset(
            Path(tmp) / "box", train_sequences=1, test_sequences=1, frames=96, width=640,
            height=480)
        reader = SevenScenesReader(root, "train")
        print(f"\n### data loader ({reader.rig.width}x{reader.rig.height} frames, "
              f"{a.workers} workers)\n\n| pipeline | samples/s |\n|---|---|")
        for label, inputs, S, N in [("fusionloc inputs, 224 px, 1024 points", ("image", "points"),
                                     224, 1024),
                                    ("fusionloc inputs, 64 px, 512 points", ("image", "points"),
                                     64, 512),
                                    ("jet depth image, 64 px", ("depth_image",), 64, 512)]:
            cfg = DataConfig(image=ImageConfig.for_size(S), sampling=SamplingConfig(num_points=N))
            ds = PoseDataset(reader, inputs, cfg, PoseNormalization.fit(reader.poses[:, :3, 3]),
                             train=True)
            loader = DataLoader(ds, batch_size=16, num_workers=a.workers,
                                worker_init_fn=worker_init, shuffle=True)
            t = time.perf_counter()
            n = sum(len(b["index"]) for b in loader)
            print(f"| {label} | {n / (time.perf_counter() - t):.1f} |")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
