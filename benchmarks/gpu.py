"""Is the CUDA path ready? One script, one table, under 8 minutes on one GPU:

1. each model's training step at the paper's size (ResNet34, 224 px, 1024 points, SSG
   PointNet++ with theta, batch 64 or --batch), AMP with GradScaler: samples/s;
2. the PointNet++ encoder forward with the default sync-free path against the checked one
   (host syncs), and farthest point sampling's share of it;
3. the data loader's rate with the machine's cores as workers (640x480 frames);
4. a short `fusionloc train` on a small rendered box room (analytic depth, no OpenGL): its
   training loss must fall;
5. `fusionloc eval` and `fusionloc predict` on the device: they must agree on a frame;
6. `torchrun --nproc_per_node 1` training with NCCL.

    python benchmarks/gpu.py [--device cuda] [--batch 64] [--steps 10] [--quick]

Without CUDA (or with --device cpu) it runs the same checks at a tiny size on the CPU, with
gloo instead of NCCL, so that the script itself is exercised; it says so above the table and
the figures are not GPU figures. Needs only what fusionloc needs beside PyTorch (see
docs/training-notes.md: the wheels to bring to a machine without network).
"""
# ruff: noqa: E402

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import csv
import json
import subprocess
import sys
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
from fusionloc.evaluation.evaluate import EvalConfig, evaluate
from fusionloc.evaluation.predict import Predictor
from fusionloc.models import ModelConfig, build_model, pointnet2
from fusionloc.models.losses import MapNetLoss
from fusionloc.models.pointnet2 import PointEncoder, PointNetConfig, farthest_point_sample
from fusionloc.training.train import LossModule, TrainConfig, train
from simloc.format import read_color, read_depth_png

ROOT = Path(__file__).resolve().parents[1]
MODELS = ["fusionloc", "pointnet_pose", "depth_posenet", "posenet", "rgbd_posenet"]
ROWS: list[tuple[str, str, str, str]] = []


def row(check: str, setting: str, result: str, status: str = "") -> None:
    ROWS.append((check, setting, result, status))
    print(f"  {check}: {result} {status}", file=sys.stderr, flush=True)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def median_time(fn, device, steps: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(steps):
        sync(device)
        t = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def fake_batch(B: int, S: int, N: int, device) -> dict:
    g = torch.Generator().manual_seed(0)
    return {"image": torch.randn(B, 3, S, S, generator=g).to(device),
            "depth_image": torch.randn(B, 3, S, S, generator=g).to(device),
            "points": (torch.rand(B, N, 3, generator=g) * 4).to(device),
            "target": torch.randn(B, 6, generator=g).to(device)}


def make_step(model, batch: dict, amp: bool, device):
    """One AMP training step of `model` as the trainer runs it (LossModule, GradScaler, Adam)."""
    module = LossModule(model, MapNetLoss().to(device))
    opt = torch.optim.Adam(module.parameters(), lr=1e-4)
    scaler = torch.amp.GradScaler("cuda", enabled=amp)

    def step():
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device.type, enabled=amp):
            loss = module(batch)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()

    return step


def training_steps(cfg: ModelConfig, S: int, N: int, B: int, steps: int, device) -> None:
    """1. one AMP training step (forward, backward, GradScaler + Adam) per model."""
    amp = device.type == "cuda"
    batch = fake_batch(B, S, N, device)
    for name in MODELS:
        model = build_model(name, cfg).to(device).train()
        t = median_time(make_step(model, batch, amp, device), device, steps)
        row("training step", f"{name}, batch {B}, {S} px, {N} points, AMP {'on' if amp else 'off'}",
            f"{B / t:.1f} samples/s ({t * 1000:.1f} ms)")
        del model
        if device.type == "cuda":
            torch.cuda.empty_cache()


def pointnet_paths(pcfg: PointNetConfig, N: int, B: int, steps: int, device) -> None:
    """2. the encoder forward: sync-free (GPU default) against the checked path; FPS alone."""
    enc = PointEncoder(pcfg, theta_dim=1024).to(device).eval()
    pts = (torch.rand(B, N, 3) * 4).to(device)
    times = {}
    for label, flag in (("sync-free", True), ("checked (host syncs)", False)):
        pointnet2.SYNC_FREE = flag
        with torch.no_grad():
            times[label] = median_time(lambda: enc(pts), device, steps)
    pointnet2.SYNC_FREE = None
    xyz = pts / pcfg.point_scale
    d2 = pointnet2.pairwise_sq_dist(xyz)
    t_fps = median_time(lambda: farthest_point_sample(xyz, int(pcfg.sa[0][0]), d2=d2), device, steps)
    ratio = times["checked (host syncs)"] / times["sync-free"]
    row("PointNet++ forward", f"B {B}, {N} points, {device.type}",
        f"sync-free {times['sync-free'] * 1000:.1f} ms, checked {times['checked (host syncs)'] * 1000:.1f} ms "
        f"({ratio:.2f}x); FPS {N}->{pcfg.sa[0][0]} {t_fps * 1000:.1f} ms")


def loader_rate(root: Path, S: int, N: int, workers: int, batches: int) -> None:
    """3. the training loader's samples/s with `workers` processes."""
    reader = SevenScenesReader(root, "train")
    cfg = DataConfig(image=ImageConfig.for_size(S), sampling=SamplingConfig(num_points=N))
    ds = PoseDataset(reader, ("image", "points"), cfg, PoseNormalization.fit(reader.poses[:, :3, 3]),
                     train=True)
    loader = DataLoader(ds, batch_size=16, num_workers=workers, worker_init_fn=worker_init,
                        shuffle=True, pin_memory=torch.cuda.is_available())
    it = iter(loader)
    next(it)  # workers started
    t, n = time.perf_counter(), 0
    for _, b in zip(range(batches), it):
        n += len(b["index"])
    row("data loader", f"{reader.rig.width}x{reader.rig.height} frames, {S} px + {N} points, "
        f"{workers} workers", f"{n / (time.perf_counter() - t):.1f} samples/s")


def short_training(root: Path, out: Path, device: str, epochs: int, size: int, points: int) -> Path:
    """4. `fusionloc train` in-process; the training loss of the last epoch must be below the first's."""
    cfg = TrainConfig(data=str(root), model="fusionloc", out=str(out), epochs=epochs, batch_size=16,
                      lr=1e-3, workers=2, device=device, progress=False,
                      model_config=ModelConfig(backbone="resnet18", pretrained="none", feat_dim=256,
                                               fusion_dim=256, theta_dim=256, point=PointNetConfig.small()),
                      data_config=DataConfig(image=ImageConfig.for_size(size), cache=True,
                                             sampling=SamplingConfig(num_points=points)))
    t = time.perf_counter()
    train(cfg)
    rows = list(csv.DictReader(open(out / "metrics.csv", newline="")))
    first, last = float(rows[0]["train_loss"]), float(rows[-1]["train_loss"])
    row("short training", f"fusionloc small, {epochs} epochs, {cfg.data_config.image.crop} px, {device}",
        f"loss {first:.3f} -> {last:.3f} in {time.perf_counter() - t:.0f} s",
        "PASS" if last < first else "FAIL: the loss did not fall")
    return out / "best.pt"


def eval_and_predict(root: Path, ckpt: Path, device: str) -> None:
    """5. eval over the test split and predict on its first frame: the same pose."""
    t = time.perf_counter()
    m = evaluate(EvalConfig(data=str(root), checkpoint=str(ckpt), out=str(ckpt.parent / "eval"),
                            device=device, workers=2, progress=False))
    dt = time.perf_counter() - t
    pred = list(csv.DictReader(open(ckpt.parent / "eval" / "predictions.csv", newline="")))[0]
    stem = root / pred["frame"]
    p = Predictor.load(ckpt, device=device)
    color = read_color(f"{stem}.color.png")
    depth = read_depth_png(f"{stem}.depth.png", scale=p.rig.depth_scale)
    T = p.predict(color, depth)
    t_eval = np.array([float(pred[k]) for k in ("tx_pred", "ty_pred", "tz_pred")])
    diff = float(np.abs(T[:3, 3] - t_eval).max())
    row("eval + predict", f"{m['frames']} test frames, {device}",
        f"eval {m['frames'] / dt:.1f} frames/s; predict vs eval {diff * 1000:.3f} mm",
        "PASS" if diff < 1e-3 else "FAIL: predict and eval disagree")


def torchrun_one(root: Path, out: Path, device: str, size: int) -> None:
    """6. torchrun --nproc_per_node 1: the process group (NCCL on CUDA) and DDP."""
    backend = "nccl" if device == "cuda" else "gloo"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "1",
           "-m", "fusionloc", "train", "--data", str(root), "--model", "pointnet_pose", "--epochs", "1",
           "--out", str(out), "--device", device, "--pretrained", "none", "--point-net", "small",
           "--points", "256", "--image-size", str(size), "--batch-size", "8", "--workers", "0",
           "--theta-dim", "64", "--no-progress"]
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    ok = p.returncode == 0 and f"process group: {backend}" in p.stderr and (out / "last.pt").is_file()
    ws = json.loads((out / "config.json").read_text())["world_size"] if ok else "?"
    row("torchrun", f"--nproc_per_node 1, {backend}", f"exit {p.returncode}, world size {ws}, "
        f"{time.perf_counter() - t:.0f} s", "PASS" if ok else f"FAIL: {p.stderr.strip()[-300:]}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--batch", type=int, default=64, help="training-step batch (the paper's 64)")
    ap.add_argument("--steps", type=int, default=10, help="timed steps per model (median)")
    ap.add_argument("--quick", action="store_true", help="tiny sizes (the CPU default)")
    a = ap.parse_args()
    warnings.simplefilter("ignore")
    device = torch.device(a.device)
    note = ""
    if device.type == "cuda" and not torch.cuda.is_available():
        print("CUDA was asked for but torch.cuda.is_available() is False", file=sys.stderr)
        return 2
    if device.type != "cuda":
        a.quick = True
        note = ("No CUDA device: the CUDA parts (AMP with GradScaler, NCCL, GPU figures) are "
                "SKIPPED; the same checks run at a tiny size on the CPU (gloo) so that the "
                "script is exercised. These are not GPU figures.")
        print(note, file=sys.stderr)
    else:
        torch.backends.cudnn.benchmark = True
    t0 = time.perf_counter()
    if a.quick:
        S, N, B, steps, pcfg = 32, 256, 4, 2, PointNetConfig.small()
        mcfg = ModelConfig(backbone="resnet18", pretrained="none", feat_dim=64, fusion_dim=64,
                           theta_dim=64, point=pcfg)
    else:
        S, N, B, steps, pcfg = 224, 1024, a.batch, a.steps, PointNetConfig()
        mcfg = ModelConfig(pretrained="none")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        w, h, frames = (160, 120, 24) if a.quick else (640, 480, 120)
        big = write_box_dataset(tmp / "loader", train_sequences=1, test_sequences=1, frames=frames,
                                width=w, height=h)
        small = write_box_dataset(tmp / "box", train_sequences=3, test_sequences=1,
                                  frames=24 if a.quick else 200, width=160, height=120, seed=1)
        training_steps(mcfg, S, N, B, steps, device)
        pointnet_paths(pcfg, N, B, steps, device)
        loader_rate(big, S, N, min(os.cpu_count() or 1, 16), 4 if a.quick else 30)
        ckpt = short_training(small, tmp / "short", device.type, 3 if a.quick else 8,
                              32 if a.quick else 64, 128 if a.quick else 512)
        eval_and_predict(small, ckpt, device.type)
        torchrun_one(small, tmp / "ddp", device.type, 32)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    print(f"\n### benchmarks/gpu.py on {name} (torch {torch.__version__}, "
          f"{time.perf_counter() - t0:.0f} s in all)\n")
    if note:
        print(note + "\n")
    print("| check | setting | result | status |\n|---|---|---|---|")
    for r in ROWS:
        print("| " + " | ".join(r) + " |")
    return 1 if any(r[3].startswith("FAIL") for r in ROWS) else 0


if __name__ == "__main__":
    sys.exit(main())
