"""The torch Dataset of pose regression: a `SevenScenesReader` plus the transforms, point
sampling and pose normalisation, producing the inputs a model lists in `inputs`.

Randomness (crop offsets, point sampling) comes from a generator seeded by
(seed, epoch, frame index), so a sample is the same whatever the number of DataLoader
workers. The epoch travels with each index: `EpochSampler` yields (epoch, index) keys, so
the epoch reaches DataLoader workers that keep their own copy of the dataset (persistent
workers, as with `cache=True`), which `set_epoch` on the main process's copy cannot. With
`cache=True` each worker keeps the decoded, resized images and a subsample of each frame's
valid points in memory.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from fusionloc.data.pointcloud import (
    FewPointsError,
    SamplingConfig,
    depth_to_points,
    register_depth_to_color,
    sample_points,
)
from fusionloc.data.poses import PoseNormalization, pose_to_tq, qlog
from fusionloc.data.reader import SevenScenesReader
from fusionloc.data.transforms import (
    ImageConfig,
    color_jitter,
    crop_offsets,
    jet_depth,
    resize_shorter,
    to_normalized_tensor,
)
from fusionloc.errors import ConfigError

log = logging.getLogger("fusionloc.data.dataset")

KNOWN_INPUTS = ("image", "depth_image", "points")


@dataclass
class DataConfig:
    """Input pipeline options. register_depth: re-project depth into the colour camera
    before making depth images (real 7-Scenes depth is not registered; the pseudo-LiDAR
    always uses the depth camera). cache_points: points kept per frame by the cache."""

    image: ImageConfig = field(default_factory=ImageConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    register_depth: bool = False
    skip_bad: bool = False
    cache: bool = False
    cache_points: int = 8192

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> DataConfig:
        d = dict(d)
        image = ImageConfig(**{k: tuple(v) if isinstance(v, list) else v
                               for k, v in d.pop("image", {}).items()})
        sampling = SamplingConfig(**d.pop("sampling", {}))
        return cls(image=image, sampling=sampling, **d)


class PoseDataset(Dataset):
    """Samples: dict with the requested inputs (see fusionloc.models.networks), plus
    target (6,) float32 = normalised translation and log-quaternion, t (3,) metres and
    q (4,) of the true T_world_cam, index (frame number in the reader) and few_points
    (True when the points were sampled with replacement)."""

    def __init__(
        self,
        reader: SevenScenesReader,
        inputs: tuple[str, ...],
        cfg: DataConfig,
        normalization: PoseNormalization,
        train: bool,
        seed: int = 0,
    ):
        unknown = set(inputs) - set(KNOWN_INPUTS)
        if unknown:
            raise ConfigError(f"unknown inputs {sorted(unknown)}; known: {KNOWN_INPUTS}")
        self.reader = reader
        self.inputs = tuple(inputs)
        self.cfg = cfg
        self.norm = normalization
        self.train = train
        self.seed = int(seed)
        self.epoch = 0
        reader.load_color = "image" in inputs
        reader.load_depth = bool({"depth_image", "points"} & set(inputs))
        self.t_world, self.q_world = pose_to_tq(reader.poses)
        self.logq = qlog(self.q_world)
        self._cache: dict[int, dict] = {}

    def set_epoch(self, epoch: int) -> None:
        """The epoch of plain integer keys (this copy of the dataset only; DataLoader workers
        get theirs from EpochSampler's keys)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.reader)

    def _decoded(self, i: int) -> dict:
        """Decoded inputs of frame i (see `decode_frame`), from the cache when enabled."""
        if i in self._cache:
            return self._cache[i]
        frame = self.reader.read_or_neighbour(i)
        out = decode_frame(frame.color, frame.depth, self.reader.rig, self.inputs, self.cfg)
        if self.cfg.cache:
            pts = out.get("points")
            if pts is not None and len(pts) > self.cfg.cache_points:
                keep = np.random.default_rng([self.seed, i]).choice(
                    len(pts), self.cfg.cache_points, replace=False)
                out["points"] = pts[keep]
            self._cache[i] = out
        return out

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        """key: a frame index, or (epoch, frame index) as EpochSampler yields them."""
        if isinstance(key, tuple):
            epoch, i = int(key[0]), int(key[1])
        else:
            epoch, i = self.epoch, int(key)
        # training: fresh crops and points every epoch; testing: the same draw for every
        # frame and epoch (as `fusionloc predict` makes it)
        rng = np.random.default_rng([self.seed, epoch, i] if self.train else [self.seed])
        try:
            sample = make_sample(self._decoded(i), self.cfg, rng, self.train)
        except FewPointsError as e:
            name = self.reader.frames[i].name
            if self.cfg.sampling.policy == "skip":
                log.warning("frame %s skipped: %s", name, e)
                return self[(epoch, (i + 1) % len(self))]
            log.warning("frame %s: %s; using zero points", name, e)
            dec = dict(self._decoded(i))
            dec["points"] = np.zeros((self.cfg.sampling.num_points, 3), np.float32)
            sample = make_sample(dec, self.cfg, rng, self.train)
            sample["few_points"] = True
        t = self.t_world[i]
        sample["target"] = torch.from_numpy(
            np.concatenate([self.norm.normalize(t), self.logq[i]]).astype(np.float32))
        sample["t"] = torch.from_numpy(t.astype(np.float32))
        sample["q"] = torch.from_numpy(self.q_world[i].astype(np.float32))
        sample["index"] = i
        return sample


class EpochSampler(Sampler):
    """Wraps a sampler of frame indices (e.g. RandomSampler, DistributedSampler) to yield
    (epoch, index) keys; `set_epoch` sets both this epoch and the wrapped sampler's."""

    def __init__(self, base: Sampler):
        self.base = base
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        if hasattr(self.base, "set_epoch"):
            self.base.set_epoch(epoch)

    def __iter__(self):
        epoch = self.epoch
        return ((epoch, int(i)) for i in self.base)

    def __len__(self) -> int:
        return len(self.base)


class EpochShuffle(Sampler):
    """A permutation of range(n) that is a function of (seed, epoch) alone, so that a resumed run
    draws the same batches as one that never stopped (a generator seeded once would start over)."""

    def __init__(self, n: int, seed: int):
        self.n, self.seed, self.epoch = int(n), int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __iter__(self):
        return iter(np.random.default_rng([self.seed, self.epoch]).permutation(self.n).tolist())

    def __len__(self) -> int:
        return self.n


def decode_frame(color: np.ndarray | None, depth: np.ndarray | None, rig, inputs, cfg: DataConfig
                 ) -> dict:
    """What the inputs need from one frame, before any randomness: resized colour and jet
    depth images (uint8, shorter side = cfg.image.resize) and the valid pseudo-LiDAR points
    (M, 3) metres of the depth camera. color: (H, W, 3) uint8 RGB; depth: (H, W) metres."""
    out: dict = {}
    icfg = cfg.image
    if "image" in inputs:
        if color is None:
            raise ConfigError("the model needs a colour image, got none")
        out["image"] = resize_shorter(color, icfg.resize)
    if ("depth_image" in inputs or "points" in inputs) and depth is None:
        raise ConfigError("the model needs a depth image, got none")
    if "depth_image" in inputs:
        d = register_depth_to_color(depth, rig) if cfg.register_depth else depth
        out["depth_image"] = resize_shorter(
            jet_depth(d, icfg.jet_min_m, icfg.jet_max_m), icfg.resize, nearest=True)
    if "points" in inputs:
        out["points"] = depth_to_points(depth, rig.depth)
    return out


def make_sample(dec: dict, cfg: DataConfig, rng: np.random.Generator, train: bool) -> dict:
    """Crops (random with rng when training, centred otherwise; one offset for both images)
    and point sampling of a decoded frame -> tensors. Raises FewPointsError."""
    crop = cfg.image.crop
    offsets = None
    crops = {}
    for key in ("image", "depth_image"):
        if key in dec:
            img = dec[key]
            if offsets is None or img.shape[:2] != dec.get("image", img).shape[:2]:
                offsets = crop_offsets(img.shape[0], img.shape[1], crop, rng if train else None)
            y, x = offsets
            crops[key] = img[y : y + crop, x : x + crop]
    few, pts = False, None
    if "points" in dec:
        pts, few = sample_points(dec["points"], cfg.sampling, rng)
    if train and "image" in crops:  # drawn after the crops and points: those stay what they are without it
        crops["image"] = color_jitter(crops["image"], cfg.image.color_jitter, rng)
    sample: dict = {key: to_normalized_tensor(c, cfg.image) for key, c in crops.items()}
    if pts is not None:
        sample["points"] = torch.from_numpy(pts)
    sample["few_points"] = bool(few)
    return sample


def worker_init(worker_id: int) -> None:
    """DataLoader worker_init_fn: one thread per worker (the dataset draws all its
    randomness from generators seeded by (seed, epoch, index), not from global state)."""
    torch.set_num_threads(1)
