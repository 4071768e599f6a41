"""`fusionloc train`: fit a pose regressor on a scene's training split, validating each
epoch, with atomic `last.pt` / `best.pt`, a CSV metrics log, --resume, AMP on CUDA and
DistributedDataParallel under torchrun.

Outputs in RUNDIR: config.json (resolved), metrics.csv (one row per epoch; TensorBoard
events too when `tensorboard` is installed), last.pt, best.pt (lowest validation median
translation error, ties broken by rotation).
"""

from __future__ import annotations

import csv
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler
from tqdm import tqdm

from fusionloc.data.dataset import DataConfig, PoseDataset, worker_init
from fusionloc.data.poses import PoseNormalization
from fusionloc.data.reader import SevenScenesReader
from fusionloc.errors import ConfigError, FusionlocError, TrainingDivergedError
from fusionloc.evaluation.inference import predict_dataset, resolve_device
from fusionloc.evaluation.metrics import summarize_errors
from fusionloc.models import ModelConfig, build_model
from fusionloc.models.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint
from fusionloc.models.losses import MapNetLoss
from simloc.format import atomic_write_json

log = logging.getLogger("fusionloc.training.train")


@dataclass
class TrainConfig:
    """Training options; the defaults are the paper's recipe (Adam 1e-4, weight decay 5e-4,
    batch 64, 224 px crops of 256 px images, 1024 points, ResNet34 with ImageNet weights)."""

    data: str = ""
    model: str = "fusionloc"
    out: str = "runs/train"
    epochs: int = 100
    batch_size: int = 64
    lr: float = 1e-4
    weight_decay: float = 5e-4
    lr_schedule: str = "constant"  # constant | cosine
    beta0: float = 0.0
    gamma0: float = -3.0
    val_split: str = "test"  # test | heldout
    val_fraction: float = 0.1
    val_every: int = 1
    max_train_frames: int | None = None
    max_val_frames: int | None = None
    device: str = "cpu"
    workers: int = 2
    seed: int = 0
    init: str | None = None
    resume: bool = False
    progress: bool = True
    model_config: ModelConfig = field(default_factory=ModelConfig)
    data_config: DataConfig = field(default_factory=DataConfig)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["model_config"] = self.model_config.to_dict()
        d["data_config"] = self.data_config.to_dict()
        return d


def _dist_info() -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from torchrun's environment."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def to_device(batch: dict, device: torch.device, inputs) -> dict:
    return {k: batch[k].to(device, non_blocking=True) for k in (*inputs, "target")}


def split_heldout(reader: SevenScenesReader, fraction: float) -> tuple[list[int], list[int]]:
    """Indices (train, val): the last `fraction` of each training sequence is held out."""
    train, val = [], []
    by_seq: dict[int, list[int]] = {}
    for i, ref in enumerate(reader.frames):
        by_seq.setdefault(ref.sequence, []).append(i)
    for idx in by_seq.values():
        k = max(1, int(round(len(idx) * fraction)))
        train += idx[:-k]
        val += idx[-k:]
    return train, val


def _csv_append(path: Path, row: dict) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)


def _tensorboard(out: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard not installed
        return None
    return SummaryWriter(str(out / "tensorboard"))


def train(cfg: TrainConfig) -> dict:
    """Train as configured; returns the best validation metrics. Resumable (cfg.resume)."""
    rank, world, local_rank = _dist_info()
    distributed = world > 1
    device = resolve_device(cfg.device)
    if distributed:
        if device.type == "cuda":
            device = torch.device("cuda", local_rank)
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        return _train(cfg, device, rank, world)
    finally:
        if distributed:
            dist.destroy_process_group()


def _train(cfg: TrainConfig, device: torch.device, rank: int, world: int) -> dict:
    out = Path(cfg.out)
    main = rank == 0
    torch.manual_seed(cfg.seed + rank)
    last_path = out / "last.pt"
    resume_ckpt = None
    if cfg.resume:
        resume_ckpt = load_checkpoint(last_path)
        if resume_ckpt["model"] != cfg.model:
            raise FusionlocError(f"{last_path} is of model {resume_ckpt['model']!r}, not {cfg.model!r}")
        cfg.model_config = ModelConfig.from_dict(resume_ckpt["model_config"])
        cfg.data_config = DataConfig.from_dict(resume_ckpt["data_config"])
    elif main and last_path.exists():
        raise FusionlocError(f"{out} already holds a run (last.pt); pass --resume or another --out")

    init_ckpt = None
    if cfg.init and resume_ckpt is None:
        init_ckpt = load_checkpoint(cfg.init, expect_model=cfg.model)
        cfg.model_config = ModelConfig.from_dict(init_ckpt["model_config"])

    # data
    reader = SevenScenesReader(cfg.data, "train", skip_bad=cfg.data_config.skip_bad,
                               max_frames=cfg.max_train_frames)
    if cfg.val_split == "heldout":
        tr_idx, va_idx = split_heldout(reader, cfg.val_fraction)
        val_reader = reader.subset(va_idx)
        reader = reader.subset(tr_idx)
    elif cfg.val_split == "test":
        val_reader = SevenScenesReader(cfg.data, "test", skip_bad=cfg.data_config.skip_bad,
                                       max_frames=cfg.max_val_frames)
    else:
        raise ConfigError(f"unknown validation split {cfg.val_split!r}; expected test or heldout")
    norm = (PoseNormalization.from_dict(resume_ckpt["normalization"]) if resume_ckpt
            else PoseNormalization.fit(reader.poses[:, :3, 3]))

    # model (pretrained weights are not needed when resuming or fine-tuning)
    mcfg = cfg.model_config
    if resume_ckpt or init_ckpt:
        model = model_from_checkpoint(resume_ckpt or init_ckpt, cfg.init or str(last_path))
    else:
        model = build_model(cfg.model, mcfg)
    inputs = model.inputs
    model.to(device)
    train_ds = PoseDataset(reader, inputs, cfg.data_config, norm, train=True, seed=cfg.seed)
    val_cfg = DataConfig.from_dict(cfg.data_config.to_dict())
    val_ds = PoseDataset(val_reader, inputs, val_cfg, norm, train=False, seed=cfg.seed)

    crit = MapNetLoss(cfg.beta0, cfg.gamma0).to(device)
    params = list(model.parameters()) + list(crit.parameters())
    opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    if cfg.lr_schedule == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(cfg.epochs, 1))
    elif cfg.lr_schedule == "constant":
        sched = torch.optim.lr_scheduler.ConstantLR(opt, factor=1.0, total_iters=0)
    else:
        raise ConfigError(f"unknown lr schedule {cfg.lr_schedule!r}; expected constant or cosine")
    start_epoch, best = 0, None
    if resume_ckpt:
        crit.load_state_dict(resume_ckpt["loss_state"])
        opt.load_state_dict(resume_ckpt["optimizer"])
        sched.load_state_dict(resume_ckpt["scheduler"])
        start_epoch = int(resume_ckpt["epoch"]) + 1
        best = resume_ckpt.get("best")

    ddp_model = model
    sampler = None
    if world > 1:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
        sampler = DistributedSampler(train_ds, num_replicas=world, rank=rank, shuffle=True,
                                     seed=cfg.seed, drop_last=True)
    g = torch.Generator().manual_seed(cfg.seed)
    drop_last = len(train_ds) >= 2 * cfg.batch_size
    loader = DataLoader(train_ds, batch_size=cfg.batch_size, shuffle=sampler is None,
                        sampler=sampler, num_workers=cfg.workers, worker_init_fn=worker_init,
                        drop_last=drop_last or sampler is not None, generator=g,
                        persistent_workers=cfg.workers > 0 and cfg.data_config.cache,
                        pin_memory=device.type == "cuda")
    amp = device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=amp)

    if main:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "config.json", {**cfg.to_dict(), "normalization": norm.to_dict(),
                                                "world_size": world,
                                                "train_frames": len(train_ds),
                                                "val_frames": len(val_ds)})
    tb = _tensorboard(out) if main else None

    def ckpt_dict(epoch: int, metrics: dict) -> dict:
        return {
            "model": cfg.model, "model_config": cfg.model_config.to_dict(),
            "data_config": cfg.data_config.to_dict(), "normalization": norm.to_dict(),
            "rig": reader.rig.to_json(), "state_dict": model.state_dict(),
            "loss_state": crit.state_dict(), "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(), "epoch": epoch, "metrics": metrics, "best": best,
            "train_config": cfg.to_dict(), "seed": cfg.seed,
        }

    last_val = best or {}
    for epoch in range(start_epoch, cfg.epochs):
        ddp_model.train()
        train_ds.set_epoch(epoch)
        if sampler is not None:
            sampler.set_epoch(epoch)
        t0, seen, loss_sum = time.time(), 0, 0.0
        bar = tqdm(loader, desc=f"{cfg.model} epoch {epoch + 1}/{cfg.epochs}", leave=False,
                   disable=not (main and cfg.progress))
        for batch in bar:
            x = to_device(batch, device, inputs)
            opt.zero_grad(set_to_none=True)
            with torch.autocast("cuda", enabled=amp):
                pred = ddp_model(x)
            loss = crit(pred.float(), x["target"])
            loss_value = loss.item()  # one device sync per step
            if not math.isfinite(loss_value):
                raise TrainingDivergedError(f"loss became {loss_value} at epoch {epoch + 1}")
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
            n = x["target"].shape[0]
            seen += n
            loss_sum += loss_value * n
            post = {"loss": f"{loss_value:.3f}"}
            if best is not None:
                post["val_med"] = (f"{last_val['median_translation_m']:.3f}m/"
                                   f"{last_val['median_rotation_deg']:.1f}deg")
            bar.set_postfix(post)
        sched.step()
        train_time = time.time() - t0
        row = {"epoch": epoch + 1, "train_loss": loss_sum / max(seen, 1),
               "train_samples_per_s": seen * world / max(train_time, 1e-9),
               "lr": opt.param_groups[0]["lr"], "beta": crit.beta.item(),
               "gamma": crit.gamma.item()}
        metrics: dict = {}
        if main and ((epoch + 1) % cfg.val_every == 0 or epoch + 1 == cfg.epochs):
            res = predict_dataset(model, val_ds, device, cfg.batch_size, cfg.workers)
            metrics = summarize_errors(res["t_err_m"], res["r_err_deg"])
            last_val = metrics
            row.update({f"val_{k}": v for k, v in metrics.items() if k != "frames"})
            key = (metrics["median_translation_m"], metrics["median_rotation_deg"])
            if best is None or key < (best["median_translation_m"], best["median_rotation_deg"]):
                best = {**metrics, "epoch": epoch + 1}
                save_checkpoint(out / "best.pt", ckpt_dict(epoch, metrics))
        row["epoch_time_s"] = time.time() - t0
        if main:
            save_checkpoint(last_path, ckpt_dict(epoch, metrics))
            _csv_append(out / "metrics.csv", row)
            if tb is not None:
                for k, v in row.items():
                    if k != "epoch" and isinstance(v, float) and math.isfinite(v):
                        tb.add_scalar(k, v, epoch + 1)
            msg = (f"{cfg.model} epoch {epoch + 1}/{cfg.epochs}: loss {row['train_loss']:.3f}, "
                   f"{row['train_samples_per_s']:.1f} samples/s")
            if metrics:
                msg += (f", val median {metrics['median_translation_m']:.3f} m "
                        f"{metrics['median_rotation_deg']:.2f} deg")
            tqdm.write(msg) if cfg.progress else log.info(msg)
        if world > 1:
            dist.barrier()
    if tb is not None:
        tb.close()
    if main:
        atomic_write_json(out / "best.json", best or {})
    return best or {}
