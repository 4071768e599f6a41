"""`fusionloc train`: fit a pose regressor on a scene's training split, validating each
epoch, with atomic `last.pt` / `best.pt`, a CSV metrics log, --resume, AMP on CUDA and
DistributedDataParallel under torchrun.

Outputs in RUNDIR: config.json (resolved, with the validation split and the initialisation
used), metrics.csv (one row per epoch; TensorBoard events too when `tensorboard` is
installed), last.pt, best.pt (lowest validation median translation error, ties broken by
rotation), best.json. By default best.pt is selected on frames held out of the training split
(fusionloc.training.splits), never on the test split unless `val_split="test"` is asked for.

`Trainer` does one job per step: `build` (run folder, data, model, optimiser, loader),
`train_epoch`, `validate`, `save`; `run` loops over the epochs.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from fusionloc.data import extra
from fusionloc.data.dataset import DataConfig, EpochSampler, EpochShuffle, PoseDataset, worker_init
from fusionloc.data.poses import PoseNormalization
from fusionloc.data.reader import SevenScenesReader
from fusionloc.errors import ConfigError, FusionlocError, TrainingDivergedError
from fusionloc.evaluation.inference import predict_dataset, resolve_device
from fusionloc.evaluation.metrics import summarize_errors
from fusionloc.models import ModelConfig, build_model
from fusionloc.models.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint
from fusionloc.models.losses import MapNetLoss
from fusionloc.models.networks import weights_used
from fusionloc.training import distributed
from fusionloc.training.runlog import (
    MetricsLog,
    remove_run_files,
    run_folder_problem,
    tensorboard_writer,
    unstarted,
)
from fusionloc.training.splits import validation_split
from simloc.errors import SimlocError
from simloc.format import atomic_write_json, world_frame_of
from simloc.format.progress import progress as show_progress
from simloc.format.progress import write as progress_write

log = logging.getLogger("fusionloc.training.train")


@dataclass
class TrainConfig:
    """Training options; the defaults are the paper's recipe (Adam 1e-4, weight decay 5e-4,
    batch 64, 224 px crops of 256 px images, 1024 points, ResNet34 with ImageNet weights when
    they can be had), validated on frames held out of the training split."""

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
    val_split: str = "heldout"  # heldout | test
    val_fraction: float = 0.1
    val_every: int = 1
    max_train_frames: int | None = None
    max_val_frames: int | None = None
    device: str = "cpu"
    workers: int = 2
    seed: int = 0
    init: str | None = None
    resume: bool = False
    force: bool = False
    progress: bool = True
    model_config: ModelConfig = field(default_factory=ModelConfig)
    data_config: DataConfig = field(default_factory=DataConfig)
    extra_train: list = field(default_factory=list)  # extra training datasets in --data's world frame
    extra_ratio: float | None = None  # their share of each batch; None = in proportion to their frames
    # the pose normalisation {mean, scale} to use instead of one fitted on the training frames (a run
    # trained on renders of a twin that should share its recording's normalisation); None = fit it
    pose_normalization: dict | None = None
    # with val_split "test": --data's test split holds held-out validation frames, not the frames the
    # run is reported on (examples/real_recording.py's twin-only folder links the real recording's
    # validation blocks as its test split); the run is then not marked as selected on the test split
    test_split_is_validation: bool = False

    def to_dict(self) -> dict:
        d = asdict(self)
        d["model_config"] = self.model_config.to_dict()
        d["data_config"] = self.data_config.to_dict()
        return d


FUSED_ADAM = True  # False: torch's default implementation (one parameter at a time on the CPU), for comparison


def adam_implementation(params) -> dict:
    """Adam's `fused` / `foreach` options for these parameters. The fused kernel does the whole
    update in one pass per parameter: on the CPU at the demo recipe (ResNet18 + PointNet++, 12.6 M
    parameters) 18 ms a step against 93 ms for the default one-tensor-at-a-time loop, whose
    dozen elementwise operations per parameter read and write every state tensor again and again.
    The arithmetic is Adam's; the results agree to float32 rounding (tests/fusionloc/test_train_speed.py)."""
    devices = {p.device.type for p in params}
    if FUSED_ADAM and devices <= {"cpu", "cuda"} and all(p.dtype.is_floating_point for p in params):
        return {"fused": True, "foreach": None}
    return {"fused": None, "foreach": None}


def make_adam(params, lr: float, weight_decay: float) -> torch.optim.Adam:
    """torch.optim.Adam (L2 weight decay, as the paper's recipe) with the fastest implementation
    the parameters' device has."""
    params = list(params)
    return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, **adam_implementation(params))


def check_resumed_schedule(path: Path, ck: dict, cfg: TrainConfig) -> None:
    """A run resumes only with the learning-rate schedule it was trained with, and a cosine run
    only with its own length: the scheduler's state in the checkpoint (its T_max) would
    otherwise override the new --epochs silently, and the rate would not reach 0 where asked."""
    had = ck.get("train_config", {}).get("lr_schedule", "constant")  # runs made before schedules: constant
    if had != cfg.lr_schedule:
        raise FusionlocError(f"{path}: trained with lr_schedule {had!r}, but this run asks for "
                             f"{cfg.lr_schedule!r}; resume with --lr-schedule {had} or train into another --out")
    if had == "cosine":
        t_max = int(ck.get("scheduler", {}).get("T_max", cfg.epochs))
        if t_max != cfg.epochs:
            raise FusionlocError(f"{path}: its cosine rate falls to 0 at epoch {t_max}, but this run asks for "
                                 f"--epochs {cfg.epochs}; a cosine run resumes only to its own length")


def _leaves(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_leaves(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = list(v) if isinstance(v, tuple) else v
    return out


def options_not_used_on_resume(ck: dict, cfg: TrainConfig) -> list[str]:
    """The data and model options of this command that differ from the checkpoint's, as
    'name run-value (asked asked-value)': a resumed run keeps its own (its weights and the epochs
    already trained were made with them), so these are not used."""
    notes = []
    for part, asked in (("data_config", cfg.data_config.to_dict()), ("model_config", cfg.model_config.to_dict())):
        had, now = _leaves(ck.get(part, {})), _leaves(asked)
        notes += [f"{part}.{k} {had[k]!r} (asked {now[k]!r})" for k in sorted(had.keys() & now.keys())
                  if had[k] != now[k]]
    return notes


def to_device(batch: dict, device: torch.device, inputs) -> dict:
    return {k: batch[k].to(device, non_blocking=True) for k in (*inputs, "target")}


class LossModule(nn.Module):
    """The model and its MapNet loss as one module, so that DDP averages the gradients of the
    loss's learnt beta and gamma with the network's: forward(batch) -> scalar loss. The loss
    is computed in float32 with autocast off."""

    def __init__(self, model: nn.Module, crit: MapNetLoss):
        super().__init__()
        self.model, self.crit = model, crit

    def forward(self, batch: dict) -> torch.Tensor:
        pred = self.model(batch)
        with torch.autocast(pred.device.type, enabled=False):
            return self.crit(pred.float(), batch["target"])


def _collective(fn):
    """Run fn on this rank; every rank then agrees on whether any failed (see
    distributed.agree), so that all stop together with the failing rank's message."""
    result, error = None, None
    try:
        result = fn()
    except (FusionlocError, SimlocError, OSError) as e:
        error = str(e).strip() or type(e).__name__
    distributed.agree(error)
    return result


def selects_on_test(train_config: dict) -> bool:
    """Whether best.pt was selected on the split the run is reported on (a train_config dict)."""
    return train_config.get("val_split") == "test" and not train_config.get("test_split_is_validation", False)


class Trainer:
    """One training run (one rank of it under torchrun)."""

    def __init__(self, cfg: TrainConfig, device: torch.device, rank: int = 0, world: int = 1):
        self.cfg, self.device, self.rank, self.world = cfg, device, rank, world
        self.main = rank == 0
        self.out = Path(cfg.out)
        self.amp = device.type == "cuda"
        self.best: dict | None = None
        self.last_val: dict = {}
        self.start_epoch = 0
        self.resume_ckpt: dict | None = None
        self.init_ckpt: dict | None = None
        self.restart = False

    # ---- build -------------------------------------------------------------------------
    def build(self) -> Trainer:
        """Check the run folder and read the checkpoints (every rank), then data, model,
        optimiser, loader, and config.json."""
        torch.manual_seed(self.cfg.seed + self.rank)
        if self.device.type == "cuda":
            torch.backends.cudnn.benchmark = True  # fixed input sizes
        _collective(self._check_folder)
        _collective(self._read_checkpoints)
        _collective(self._build_data)
        _collective(self._build_model)
        self._build_optimiser()
        self._build_loader()
        _collective(self._write_config)
        return self

    def _check_folder(self) -> None:
        problem = run_folder_problem(self.out, self.cfg.resume, self.cfg.force)
        if problem:
            raise ConfigError(problem)
        self.restart = unstarted(self.out)  # a run that stopped before its first checkpoint
        if self.restart and self.cfg.resume:
            log.warning("--resume: %s holds no checkpoint (the run stopped before its first epoch ended); "
                        "training starts from the beginning", self.out)
            self.cfg.resume = False

    def _read_checkpoints(self) -> None:
        cfg = self.cfg
        if cfg.resume:
            ck = load_checkpoint(self.out / "last.pt")
            if ck["model"] != cfg.model:
                raise FusionlocError(f"{self.out / 'last.pt'} is of model {ck['model']!r}, not {cfg.model!r}")
            check_resumed_schedule(self.out / "last.pt", ck, cfg)
            ignored = options_not_used_on_resume(ck, cfg)
            if ignored:
                log.warning("--resume: %s continues with the options it was trained with, not this command's: %s",
                            self.out / "last.pt", "; ".join(ignored))
            cfg.model_config = ModelConfig.from_dict(ck["model_config"])
            cfg.data_config = DataConfig.from_dict(ck["data_config"])
            self.resume_ckpt = ck
        elif cfg.init:
            self.init_ckpt = load_checkpoint(cfg.init, expect_model=cfg.model)
            cfg.model_config = ModelConfig.from_dict(self.init_ckpt["model_config"])

    def _build_data(self) -> None:
        cfg, dcfg = self.cfg, self.cfg.data_config
        reader = SevenScenesReader(cfg.data, "train", skip_bad=dcfg.skip_bad)
        tr, va, self.split_info = validation_split(reader, cfg.val_split, cfg.val_fraction,
                                                   cfg.max_train_frames, cfg.max_val_frames,
                                                   test_is_validation=cfg.test_split_is_validation)
        if va is None:
            val_reader = SevenScenesReader(cfg.data, "test", skip_bad=dcfg.skip_bad,
                                           max_frames=cfg.max_val_frames)
        else:
            val_reader = reader.subset(va)
        self.reader = reader.subset(tr)
        self.world_frame = world_frame_of(cfg.data)  # recorded in the checkpoints (eval compares)
        self.val_frames = len(val_reader)
        ck = self.resume_ckpt
        if ck:
            self.norm = PoseNormalization.from_dict(ck["normalization"])
        elif cfg.pose_normalization is not None:
            self.norm = PoseNormalization.from_dict(cfg.pose_normalization)
        else:
            self.norm = PoseNormalization.fit(self.reader.poses[:, :3, 3])
        self.extra_readers, self.extra_sources = (extra.open_extras(cfg.data, cfg.extra_train, dcfg.skip_bad)
                                                  if cfg.extra_train else ([], []))
        # validation is sharded over the ranks: this rank's every world-th frame
        shard = list(range(self.rank, len(val_reader), self.world))
        self.val_reader = val_reader.subset(shard) if shard else None

    def _build_model(self) -> None:
        cfg = self.cfg
        ck = self.resume_ckpt or self.init_ckpt
        if ck is not None:  # pretrained weights are not needed when resuming or fine-tuning
            model = model_from_checkpoint(ck, cfg.init or str(self.out / "last.pt"))
            self.weights = (self.resume_ckpt.get("pretrained_used", "checkpoint") if self.resume_ckpt
                            else f"checkpoint {cfg.init}")
        else:
            model = build_model(cfg.model, cfg.model_config)
            self.weights = weights_used(model)
        self.model = model.to(self.device)
        self.crit = MapNetLoss(cfg.beta0, cfg.gamma0).to(self.device)
        self.module: nn.Module = LossModule(self.model, self.crit)
        if dist.is_initialized():
            self.module = nn.parallel.DistributedDataParallel(
                self.module, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        inputs = model.inputs
        self.train_ds = PoseDataset(self.reader, inputs, cfg.data_config, self.norm, train=True,
                                    seed=cfg.seed)
        self.n_real = len(self.train_ds)
        if self.extra_readers:  # real + extra frames, normalised with --data's normalisation
            self.train_ds = extra.mixed_train_set(self.train_ds, self.extra_readers, cfg.data_config, self.norm)
        val_cfg = copy.deepcopy(cfg.data_config)
        self.val_ds = (PoseDataset(self.val_reader, inputs, val_cfg, self.norm, train=False,
                                   seed=cfg.seed) if self.val_reader is not None else None)

    def _build_optimiser(self) -> None:
        cfg = self.cfg
        params = list(self.model.parameters()) + list(self.crit.parameters())
        self.opt = make_adam(params, cfg.lr, cfg.weight_decay)
        if cfg.lr_schedule == "cosine":
            self.sched = torch.optim.lr_scheduler.CosineAnnealingLR(self.opt, T_max=max(cfg.epochs, 1))
        elif cfg.lr_schedule == "constant":
            self.sched = torch.optim.lr_scheduler.ConstantLR(self.opt, factor=1.0, total_iters=0)
        else:
            raise ConfigError(f"unknown lr schedule {cfg.lr_schedule!r}; expected constant or cosine")
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)
        ck = self.resume_ckpt
        if ck:
            self.crit.load_state_dict(ck["loss_state"])
            self.opt.load_state_dict(ck["optimizer"])  # a checkpoint's own implementation choice...
            for group in self.opt.param_groups:  # ...gives way to this run's (the same update)
                group.update(adam_implementation(params))
            self.sched.load_state_dict(ck["scheduler"])
            if ck.get("scaler"):
                self.scaler.load_state_dict(ck["scaler"])
            self.start_epoch = int(ck["epoch"]) + 1
            self.best = ck.get("best")
            self.last_val = self.best or {}

    def _build_loader(self) -> None:
        """Shuffled (per rank under DDP: every rank gets the same number of samples, the
        last partial share padded by DistributedSampler rather than dropped), with the epoch
        carried by each key so that persistent workers draw fresh crops and points."""
        cfg = self.cfg
        g = torch.Generator().manual_seed(cfg.seed)
        if self.extra_readers:
            self.sampler = extra.MixedBatchSampler(
                self.n_real, len(self.train_ds) - self.n_real, cfg.batch_size, cfg.extra_ratio, seed=cfg.seed,
                drop_last=self.n_real >= 2 * cfg.batch_size, rank=self.rank, world=self.world, keys=True)
            self.loader = DataLoader(
                self.train_ds, batch_sampler=self.sampler, num_workers=cfg.workers, worker_init_fn=worker_init,
                generator=g, persistent_workers=cfg.workers > 0 and cfg.data_config.cache,
                pin_memory=self.device.type == "cuda")
            return
        if dist.is_initialized():
            base = DistributedSampler(self.train_ds, num_replicas=self.world, rank=self.rank,
                                      shuffle=True, seed=cfg.seed, drop_last=False)
        else:
            base = EpochShuffle(len(self.train_ds), cfg.seed)
        self.sampler = EpochSampler(base)
        per_rank = len(self.sampler)  # the same on every rank
        self.loader = DataLoader(
            self.train_ds, batch_size=cfg.batch_size, sampler=self.sampler,
            num_workers=cfg.workers, worker_init_fn=worker_init,
            drop_last=per_rank >= 2 * cfg.batch_size, generator=g,
            persistent_workers=cfg.workers > 0 and cfg.data_config.cache,
            pin_memory=self.device.type == "cuda")

    def _write_config(self) -> None:
        if (self.cfg.force or self.restart) and not self.cfg.resume and self.main:
            removed = remove_run_files(self.out)
            if removed:
                log.warning("%s: removed %s from %s", "--force" if self.cfg.force else "no checkpoint yet",
                            ", ".join(removed), self.out)
        if self.main:
            self.out.mkdir(parents=True, exist_ok=True)
            atomic_write_json(self.out / "config.json", {
                **self.cfg.to_dict(), "normalization": self.norm.to_dict(),
                "world_size": self.world, "train_frames": len(self.train_ds),
                "val_frames": self.val_frames, "validation": self.split_info,
                "model_selection_on_test": selects_on_test(self.cfg.to_dict()),
                "pretrained_used": self.weights, **self._extra_record()})
            self.metrics_log = MetricsLog(self.out / "metrics.csv",
                                          keep_epochs=self.start_epoch if self.cfg.resume else None)
            self.tb = tensorboard_writer(self.out)
        if selects_on_test(self.cfg.to_dict()):
            log.warning("best.pt is selected on the test split (--val-split test); its test "
                        "error is not an unbiased estimate")

    def _extra_record(self) -> dict:
        """What config.json and checkpoints say about --extra-train (nothing without it)."""
        if not self.extra_readers:
            return {}
        return {"extra_data": [e.to_dict() for e in self.extra_sources], "extra_ratio_used": self.sampler.ratio,
                "real_train_frames": self.n_real}

    # ---- epoch -------------------------------------------------------------------------
    def train_epoch(self, epoch: int) -> dict:
        """One pass over the training data; returns the metrics.csv fields of training."""
        cfg = self.cfg
        self.module.train()
        # dropout's draws are a function of (seed, rank, epoch), like the batches: a resumed run
        # continues exactly as one that never stopped
        torch.manual_seed(int(np.random.SeedSequence([cfg.seed, self.rank, epoch]).generate_state(1)[0]))
        self.sampler.set_epoch(epoch)
        self.train_ds.set_epoch(epoch)
        t0, seen, steps, loss_sum = time.time(), 0, 0, 0.0
        bar = show_progress(self.loader, desc=f"{cfg.model} epoch {epoch + 1}/{cfg.epochs}", unit="batch", leave=False,
                       disable=not (self.main and cfg.progress))
        for batch in bar:
            x = to_device(batch, self.device, self.model.inputs)
            self.opt.zero_grad(set_to_none=True)
            with torch.autocast(self.device.type, enabled=self.amp):
                loss = self.module(x)
            loss_value = loss.item()  # one device sync per step
            if not math.isfinite(loss_value):
                raise TrainingDivergedError(f"loss became {loss_value} at epoch {epoch + 1}")
            self.scaler.scale(loss).backward()
            self.scaler.step(self.opt)
            self.scaler.update()
            n = x["target"].shape[0]
            seen, steps, loss_sum = seen + n, steps + 1, loss_sum + loss_value * n
            post = {"loss": f"{loss_value:.3f}"}
            if self.last_val:
                post["val_med"] = (f"{self.last_val['median_translation_m']:.3f}m/"
                                   f"{self.last_val['median_rotation_deg']:.1f}deg")
            bar.set_postfix(post)
        if steps == 0:
            raise FusionlocError(f"epoch {epoch + 1}: no training step ({len(self.sampler)} "
                                 f"samples on this process, batch size {cfg.batch_size})")
        lr = self.opt.param_groups[0]["lr"]  # the rate this epoch trained at, before the schedule moves it
        self.sched.step()
        dt = time.time() - t0
        return {"epoch": epoch + 1, "train_loss": loss_sum / seen,
                "train_samples_per_s": seen * self.world / max(dt, 1e-9), "train_steps": steps,
                "lr": lr, "beta": self.crit.beta.item(),
                "gamma": self.crit.gamma.item()}

    def validates(self, epoch: int) -> bool:
        return (epoch + 1) % self.cfg.val_every == 0 or epoch + 1 == self.cfg.epochs

    def validate(self) -> dict:
        """Errors on the validation set, each rank predicting its shard; every rank returns
        the metrics of the whole set (with rank 0's BatchNorm statistics, those it saves)."""
        distributed.broadcast_buffers(self.model)
        if self.val_ds is not None:
            res = predict_dataset(self.model, self.val_ds, self.device, self.cfg.batch_size,
                                  self.cfg.workers)
            parts = {"t": res["t_err_m"], "r": res["r_err_deg"]}
        else:
            parts = {"t": np.zeros(0), "r": np.zeros(0)}
        parts = distributed.gather_arrays(parts)
        return summarize_errors(parts["t"], parts["r"])

    def improves(self, metrics: dict) -> bool:
        key = (metrics["median_translation_m"], metrics["median_rotation_deg"])
        return self.best is None or key < (self.best["median_translation_m"],
                                           self.best["median_rotation_deg"])

    # ---- save --------------------------------------------------------------------------
    def checkpoint(self, epoch: int, metrics: dict) -> dict:
        cfg = self.cfg
        return {
            "model": cfg.model, "model_config": cfg.model_config.to_dict(),
            "data_config": cfg.data_config.to_dict(), "normalization": self.norm.to_dict(),
            "rig": self.reader.rig.to_json(), "state_dict": self.model.state_dict(),
            "loss_state": self.crit.state_dict(), "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict(), "scaler": self.scaler.state_dict(),
            "epoch": epoch, "metrics": metrics, "best": self.best,
            "train_config": cfg.to_dict(), "seed": cfg.seed, "validation": self.split_info,
            "pretrained_used": self.weights, "world_frame": self.world_frame, **self._extra_record(),
        }

    def save(self, epoch: int, row: dict, metrics: dict, improved: bool) -> None:
        """best.pt (when improved), last.pt, the metrics.csv row and TensorBoard (rank 0)."""
        if not self.main:
            return
        ckpt = self.checkpoint(epoch, metrics)
        if improved:
            save_checkpoint(self.out / "best.pt", ckpt)
        save_checkpoint(self.out / "last.pt", ckpt)
        self.metrics_log.append(row)
        if self.tb is not None:
            for k, v in row.items():
                if k != "epoch" and isinstance(v, float) and math.isfinite(v):
                    self.tb.add_scalar(k, v, epoch + 1)
        msg = (f"{self.cfg.model} epoch {epoch + 1}/{self.cfg.epochs}: loss "
               f"{row['train_loss']:.3f}, {row['train_samples_per_s']:.1f} samples/s")
        if metrics:
            msg += (f", val median {metrics['median_translation_m']:.3f} m "
                    f"{metrics['median_rotation_deg']:.2f} deg")
        progress_write(msg) if self.cfg.progress else log.info(msg)

    # ---- run ---------------------------------------------------------------------------
    def run(self) -> dict:
        """Train from start_epoch to cfg.epochs; returns the best validation metrics."""
        if self.main:
            log.info("%s: %d training frames, validation on %s (%d frames); image backbone: %s",
                     self.cfg.model, len(self.train_ds), self.split_info["description"],
                     self.val_frames, self.weights)
        for epoch in range(self.start_epoch, self.cfg.epochs):
            t0 = time.time()
            row = self.train_epoch(epoch)
            metrics, improved = {}, False
            if self.validates(epoch):
                metrics = self.validate()
                self.last_val = metrics
                row.update({f"val_{k}": v for k, v in metrics.items()})
                improved = self.improves(metrics)
                if improved:
                    self.best = {**metrics, "epoch": epoch + 1}
            row["epoch_time_s"] = time.time() - t0
            self.save(epoch, row, metrics, improved)
            distributed.barrier()
        if self.main:
            if self.tb is not None:
                self.tb.close()
            atomic_write_json(self.out / "best.json", self.best or {})
        return self.best or {}


def train(cfg: TrainConfig) -> dict:
    """Train as configured; returns the best validation metrics. Resumable (cfg.resume)."""
    rank, world, local_rank = distributed.dist_info()
    device = resolve_device(cfg.device)
    launched = distributed.launched() and not dist.is_initialized()
    if launched:
        if device.type == "cuda":
            device = torch.device("cuda", local_rank)
            torch.cuda.set_device(device)
        distributed.init_group(device)
    try:
        return Trainer(cfg, device, rank, world).build().run()
    finally:
        if launched and dist.is_initialized():
            dist.destroy_process_group()
