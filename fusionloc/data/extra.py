"""Extra training data (`fusionloc train --extra-train DIR [--extra-ratio R]`): frames of other
datasets in the same world frame as `--data` (renders of its digital twin, for example), mixed
into every batch in a given share.

- `check_world_frames` refuses an extra dataset whose manifest names another world frame than
  the one of `--data` (`simloc.format.world_frame_of`); poses of two frames cannot be mixed.
- `MixedBatchSampler` yields batches of indices into `ConcatDataset([real, *extras])`: every real
  frame once per epoch (shuffled), and in batch b exactly floor((b+1) R B) - floor(b R B) extra
  frames (so the share over an epoch is R, and each batch is within one frame of R B), drawn
  without replacement from a shuffled cycle over all extra frames. The default R is the extra
  frames' share of all frames. Shuffles are seeded by (seed, epoch): call `set_epoch`.
- The pose normalisation is the caller's, fitted on `--data` alone; the extra datasets reuse it.
"""

from __future__ import annotations

import bisect
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset, Sampler

from fusionloc.data.dataset import DataConfig, PoseDataset
from fusionloc.data.poses import PoseNormalization
from fusionloc.data.reader import SevenScenesReader
from fusionloc.errors import ConfigError
from simloc.format import manifest_or_none, world_frame_of

log = logging.getLogger("fusionloc.data.extra")


@dataclass(frozen=True)
class ExtraSource:
    """One --extra-train dataset: its folder, frame count and world frame (recorded in reports)."""

    path: str
    frames: int
    world_frame: str
    twin: dict | None = None  # the manifest's twin entry (mesh, source) when it renders a twin

    def to_dict(self) -> dict:
        return {"path": self.path, "frames": self.frames, "world_frame": self.world_frame, "twin": self.twin}


def check_distinct(data: str | Path, extras: list[str | Path]) -> None:
    """No --extra-train folder is --data itself or given twice: its frames would count twice, and
    --data's held-out validation frames would enter training through it."""
    seen = {Path(data).resolve(): f"--data {data}"}
    for e in extras:
        key = Path(e).resolve()
        if key in seen:
            raise ConfigError(f"--extra-train {e}: the same folder as {seen[key]}; its frames would be counted twice"
                              + (" and the validation frames held out of --data would enter training"
                                 if seen[key].startswith("--data") else "") + "; give each dataset once")
        seen[key] = f"--extra-train {e}"


def check_ratio_for_batch(ratio: float, batch_size: int) -> None:
    """--extra-ratio leaves at least one real frame in every batch of `batch_size`."""
    check_ratio(ratio)
    if ratio > 0 and math.ceil(ratio * batch_size - 1e-9) >= batch_size:
        raise ConfigError(f"--extra-ratio {ratio} leaves no real frame in some batches of --batch-size {batch_size} "
                          f"(expected at most {(batch_size - 1) / batch_size:g})")


def check_world_frames(data: str | Path, extras: list[str | Path]) -> list[str]:
    """World frames of the extra datasets, checked to be the one of `data`; raises ConfigError."""
    check_distinct(data, extras)
    want = world_frame_of(data)
    out = []
    for e in extras:
        if not Path(e).is_dir():
            raise ConfigError(f"--extra-train {e}: dataset folder not found")
        got = world_frame_of(e)
        if got != want:
            named = "its manifest names" if manifest_or_none(e) is not None else "it has no manifest.json, so it is in"
            raise ConfigError(f"--extra-train {e}: {named} world frame {got!r}, but --data {data} is in {want!r}; "
                              f"extra frames must share the training data's world frame (render them from a twin "
                              f"of --data: simloc reconstruct --data {data}, then simloc render --scene TWIN.ply)")
        if (manifest_or_none(e) or {}).get("foreign_trajectory"):
            log.warning("--extra-train %s: rendered with --foreign-trajectory (poses of another world frame taken "
                        "as the twin's); its labels are only as right as that assumption", e)
        out.append(got)
    return out


def extra_sources(extras: list[str | Path], frames: list[int], world_frames: list[str]) -> list[ExtraSource]:
    return [ExtraSource(str(Path(e).resolve()), int(n), wf, (manifest_or_none(e) or {}).get("twin"))
            for e, n, wf in zip(extras, frames, world_frames)]


def open_extras(data: str | Path, extras: list[str | Path], skip_bad: bool = False
                ) -> tuple[list[SevenScenesReader], list[ExtraSource]]:
    """Readers of the extra datasets' training splits, after the world-frame check."""
    wfs = check_world_frames(data, extras)
    readers = [SevenScenesReader(e, "train", skip_bad=skip_bad) for e in extras]
    return readers, extra_sources(extras, [len(r) for r in readers], wfs)


class MixedDataset(Dataset):
    """The real dataset followed by the extra ones, indexed 0..len-1 (real first), by an index or
    an (epoch, index) key as `MixedBatchSampler` yields them (so persistent DataLoader workers draw
    fresh crops and points each epoch)."""

    def __init__(self, parts: list[PoseDataset]):
        self.datasets = list(parts)
        self.starts = np.cumsum([0] + [len(d) for d in self.datasets]).tolist()
        self.epoch = 0

    def __len__(self) -> int:
        return self.starts[-1]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        for d in self.datasets:
            d.set_epoch(epoch)

    def __getitem__(self, key):
        epoch, i = (int(key[0]), int(key[1])) if isinstance(key, tuple) else (self.epoch, int(key))
        k = bisect.bisect_right(self.starts, i) - 1
        if not 0 <= i < len(self):
            raise IndexError(i)
        return self.datasets[k][(epoch, i - self.starts[k])]


def mixed_train_set(real: PoseDataset, extra_readers: list[SevenScenesReader], cfg: DataConfig,
                    normalization: PoseNormalization) -> MixedDataset:
    """MixedDataset([real, *extras]); the extras use the real dataset's inputs, seed and
    `normalization` (fitted on --data alone), so their targets are in the same normalised frame."""
    parts = [real] + [PoseDataset(r, real.inputs, cfg, normalization, train=True, seed=real.seed)
                      for r in extra_readers]
    return MixedDataset(parts)


def set_epoch(dataset: MixedDataset, sampler: MixedBatchSampler, epoch: int) -> None:
    """Fresh crops and points (every part) and a fresh shuffle (the sampler) for `epoch`."""
    dataset.set_epoch(epoch)
    sampler.set_epoch(epoch)


def default_ratio(n_real: int, n_extra: int) -> float:
    """The extra frames' share of all frames (each frame drawn about once per epoch)."""
    return n_extra / (n_real + n_extra) if n_real + n_extra else 0.0


def check_ratio(ratio: float) -> float:
    if not (math.isfinite(ratio) and 0.0 <= ratio < 1.0):
        raise ConfigError(f"--extra-ratio {ratio}: expected a share of each batch in [0, 1)")
    return float(ratio)


class MixedBatchSampler(Sampler):
    """Batches of indices into ConcatDataset([real, *extras]): real indices 0..n_real-1, extra
    indices n_real..n_real+n_extra-1. See the module docstring for the share per batch.

    rank/world: with several processes each takes every world-th batch (rank first).
    """

    def __init__(self, n_real: int, n_extra: int, batch_size: int, ratio: float | None = None, seed: int = 0,
                 drop_last: bool = False, rank: int = 0, world: int = 1, keys: bool = False):
        if n_real <= 0:
            raise ConfigError("the training split has no frame")
        if batch_size <= 0:
            raise ConfigError(f"batch size {batch_size}: expected a positive integer")
        self.n_real, self.n_extra, self.batch_size = int(n_real), int(n_extra), int(batch_size)
        self.ratio = default_ratio(n_real, n_extra) if ratio is None else check_ratio(ratio)
        if self.n_extra == 0:
            self.ratio = 0.0
        if self.ratio > 0 and math.ceil(self.ratio * self.batch_size - 1e-9) >= self.batch_size:
            raise ConfigError(f"--extra-ratio {self.ratio} leaves no real frame in some batches of {batch_size}")
        self.seed, self.drop_last, self.rank, self.world = int(seed), bool(drop_last), int(rank), int(world)
        self.keys = bool(keys)  # yield (epoch, index) keys instead of indices
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _extra_in(self, b: int) -> int:
        rb = self.ratio * self.batch_size
        return int(math.floor((b + 1) * rb + 1e-9) - math.floor(b * rb + 1e-9))

    def _plan(self) -> list[tuple[int, int]]:
        """(real, extra) counts of every batch of the epoch, until every real frame is used."""
        plan, used, b = [], 0, 0
        while used < self.n_real:
            k = self._extra_in(b)
            r = min(self.batch_size - k, self.n_real - used)
            if r < self.batch_size - k and self.drop_last:
                break
            plan.append((r, k))
            used += r
            b += 1
        return plan

    def __len__(self) -> int:
        n = len(self._plan())
        return len(range(self.rank, n, self.world))

    def __iter__(self):
        rng = np.random.default_rng([self.seed, self.epoch])
        real = rng.permutation(self.n_real)
        cycle, pos = (rng.permutation(self.n_extra) if self.n_extra else np.zeros(0, np.int64)), 0
        batches, at = [], 0
        for r, k in self._plan():
            idx = list(real[at:at + r])
            at += r
            for _ in range(k):
                if pos == len(cycle):
                    cycle, pos = rng.permutation(self.n_extra), 0
                idx.append(self.n_real + int(cycle[pos]))
                pos += 1
            batches.append([(self.epoch, int(i)) if self.keys else int(i) for i in rng.permutation(idx)])
        yield from batches[self.rank::self.world]
