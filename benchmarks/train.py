"""Training throughput on the CPU: samples/s of one training step (forward, backward, Adam)
for each model at 224 px (paper) and at a CPU-friendly size, the data loader's own
samples/s, FusionLoc's step time relative to ResNet34 alone, and predict latency at batch 1.

    .venv/bin/python benchmarks/train.py [--data SCENE] [--batch 16] [--steps 5] [--quick]
    .venv/bin/python benchmarks/train.py --demo-step [--repeats 3] [--threads 1]

--demo-step: the training step of `fusionloc demo` (its recipe: ResNet18 at 64 px, 512 points,
small PointNet++, batch 32, --cache, one loader worker) through the real Trainer.train_epoch on
box-room frames of 160x120 (the demo's size), the current code against the same code with
torch's default Adam (fusionloc.training.train.FUSED_ADAM = False, the implementation before),
epochs alternating between the two so that both meet the same machine load; then a profile of
the step by kind of work (torch.profiler, self CPU time).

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


PROFILE_KINDS = (  # torch.profiler op names -> what they are, for the --demo-step breakdown
    ("convolution (ResNet)", ("conv", "mkldnn")),
    ("batch norm", ("batch_norm",)),
    ("matrix products (PointNet MLPs, FC layers, attention, distances)", ("aten::mm", "aten::addmm", "aten::bmm",
                                                                           "aten::baddbmm", "aten::linear")),
    ("pooling and max (ResNet max-pool, PointNet max over neighbours)", ("max", "pool")),
    ("gathers, scatters, top-k, where (grouping, ball query)", ("gather", "scatter", "topk", "where", "index")),
    ("ReLU", ("relu", "threshold", "clamp")),
)
PHASES = ("next batch from the loader", "to device", "zero_grad", "forward + loss", "backward", "Adam step")


def demo_trainers(root: Path, out: Path):
    """Two Trainers of the demo recipe on `root`, the same seed: (default Adam, current code)."""
    from fusionloc.experiments.demo import DemoConfig, demo_train_config
    from fusionloc.training import train as train_mod

    trainers = []
    for fused in (False, True):
        train_mod.FUSED_ADAM = fused
        cfg = demo_train_config(DemoConfig(progress=False))
        cfg.data, cfg.model, cfg.out, cfg.force = str(root), "fusionloc", str(out / str(fused)), True
        cfg.val_every = 10**6  # no validation: the training step only
        tr = train_mod.Trainer(cfg, torch.device("cpu")).build()
        tr.train_epoch(0)  # fills the frame cache of the loader's worker
        trainers.append(tr)
    train_mod.FUSED_ADAM = True
    return trainers


def step_phases(tr, steps: int) -> dict[str, tuple[float, float]]:
    """(wall ms, CPU ms) per step of each phase of Trainer.train_epoch's loop, over `steps` steps."""
    from fusionloc.training.train import to_device

    acc = {k: [0.0, 0.0] for k in PHASES}
    it = iter(tr.loader)

    def lap(phase, t, c):
        acc[phase][0] += time.perf_counter() - t
        acc[phase][1] += time.process_time() - c
        return time.perf_counter(), time.process_time()

    for _ in range(steps):
        t, c = time.perf_counter(), time.process_time()
        b = next(it)
        t, c = lap("next batch from the loader", t, c)
        x = to_device(b, tr.device, tr.model.inputs)
        t, c = lap("to device", t, c)
        tr.opt.zero_grad(set_to_none=True)
        t, c = lap("zero_grad", t, c)
        loss = tr.module(x)
        loss.item()
        t, c = lap("forward + loss", t, c)
        loss.backward()
        t, c = lap("backward", t, c)
        tr.opt.step()
        lap("Adam step", t, c)
    return {k: (v[0] / steps * 1e3, v[1] / steps * 1e3) for k, v in acc.items()}


def op_kinds(tr, steps: int = 3) -> list[tuple[str, float]]:
    """Self CPU ms per step of forward + backward by kind of operation (PROFILE_KINDS)."""
    import torch.profiler as tp

    from fusionloc.training.train import to_device

    batches = [to_device(b, tr.device, tr.model.inputs) for _, b in zip(range(steps), tr.loader)]
    with tp.profile(activities=[tp.ProfilerActivity.CPU]) as prof:
        for x in batches:
            tr.opt.zero_grad(set_to_none=True)
            tr.module(x).backward()
    totals = {k: 0.0 for k, _ in PROFILE_KINDS}
    totals["other elementwise and bookkeeping"] = 0.0
    for ev in prof.key_averages():
        kind = next((k for k, keys in PROFILE_KINDS if any(key.lower() in ev.key.lower() for key in keys)),
                    "other elementwise and bookkeeping")
        totals[kind] += ev.self_cpu_time_total / 1e3 / len(batches)
    return sorted(totals.items(), key=lambda kv: -kv[1])


def demo_step(a) -> None:
    torch.set_num_threads(a.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, load average {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(a.data) if a.data else write_box_dataset(
            Path(tmp) / "box", train_sequences=2, test_sequences=1, frames=160, width=160, height=120)
        old, new = demo_trainers(root, Path(tmp) / "runs")
        print(f"{len(new.train_ds)} training frames, batch {new.cfg.batch_size}, {new.cfg.workers} loader worker, "
              f"cache {new.cfg.data_config.cache}")
        rows = []
        for r in range(a.repeats):
            pair = []
            for tr in (old, new):
                c = time.process_time()
                row = tr.train_epoch(1 + r)
                pair.append((row["train_samples_per_s"], row["train_steps"] * tr.cfg.batch_size /
                             max(time.process_time() - c, 1e-9)))
            rows.append(pair)
            print(f"run {r + 1}: default Adam {pair[0][0]:.1f} samples/s, fused Adam {pair[1][0]:.1f} samples/s "
                  f"(wall clock; {pair[1][0] / pair[0][0]:.2f}x), per CPU second of the main process "
                  f"{pair[0][1]:.1f} and {pair[1][1]:.1f} ({pair[1][1] / pair[0][1]:.2f}x)")
        wall = np.median([p[1][0] / p[0][0] for p in rows])
        cpu = np.median([p[1][1] / p[0][1] for p in rows])
        print(f"\nmedian of {a.repeats} pairs: {wall:.2f}x samples/s wall clock, {cpu:.2f}x per CPU second; "
              f"load average at the end {os.getloadavg()[0]:.1f}")
        phases = {label: step_phases(tr, 2 * a.repeats) for label, tr in (("before", old), ("after", new))}
        print(f"\nwhere a step goes (ms per step of {new.cfg.batch_size}, mean over {2 * a.repeats} "
              "steps)\n\n| phase | before wall | before CPU | after wall | after CPU |\n|---|---|---|---|---|")
        for k in PHASES:
            (bw, bc), (aw, ac) = phases["before"][k], phases["after"][k]
            print(f"| {k} | {bw:.1f} | {bc:.1f} | {aw:.1f} | {ac:.1f} |")
        kinds = op_kinds(new)
        total = sum(v for _, v in kinds)
        print(f"\nforward + backward by kind of operation (after): {total:.0f} ms of self CPU time per step "
              "(torch.profiler, 3 steps; the profiler's own overhead included)\n\n| kind | ms per step | share |"
              "\n|---|---|---|")
        for k, v in kinds:
            print(f"| {k} | {v:.0f} | {v / total * 100:.0f} % |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", default=None)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="CPU-friendly size only")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--demo-step", action="store_true", help="the demo recipe's training step, before and after")
    ap.add_argument("--repeats", type=int, default=3, help="--demo-step: pairs of epochs")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads(), help="--demo-step: torch threads")
    a = ap.parse_args()
    if a.demo_step:
        demo_step(a)
        return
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
