"""What a pose regressor trains on beside a real recording and its digital twin's views
(examples/real_recording.py `--variants`), and how many optimisation steps one epoch of each is.

- `real`: the recording's training split less its held-out validation blocks
  (`fusionloc.training.splits`).
- `real+twin`: the same real frames plus the twin's views in a fixed share R of every batch
  (`fusionloc train --extra-train VIEWS --extra-ratio R`); an epoch is one pass over the real
  frames, so it has n_real / ((1 - R) B) batches.
- `twin`: the twin's views only. No real frame is trained on: training reads `write_twin_data`'s
  folder, whose training split is the views and whose test split is the recording's held-out
  validation blocks (best.pt is selected on those real frames; the recording's test split is
  only evaluated). Its pose normalisation is the real training frames' (`pose_normalization`),
  so that `twin-then-real` continues in the same normalised frame.
- `twin-then-real`: the `twin` run's last.pt after a share of the budget, then the real frames
  for the rest (`fusionloc train --init`).

Budgets are optimisation steps; a run stops at whole epochs, so `epochs_for` rounds and the
caller reports the steps actually taken (equal across variants when the epochs divide them).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np

from fusionloc.data import extra
from fusionloc.data.poses import PoseNormalization
from fusionloc.data.reader import SevenScenesReader
from fusionloc.errors import ConfigError
from simloc.format import (
    atomic_write_json,
    atomic_write_text,
    frame_stem,
    read_rig,
    sequence_dir_name,
    world_frame_of,
    write_split,
)

VARIANTS = ("real", "real+twin", "twin", "twin-then-real")
TWIN_DATA_FORMAT = "real-recording-twin-only"


def parse_variants(text: str) -> list[str]:
    """'real,real+twin' -> ['real', 'real+twin'] (order kept, duplicates dropped)."""
    got = list(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
    bad = [v for v in got if v not in VARIANTS]
    if not got or bad:
        raise ConfigError(f"--variants {text!r}: unknown {', '.join(map(repr, bad)) or 'empty list'}; "
                          f"expected a comma-separated list of {', '.join(VARIANTS)}")
    return got


def plain_steps_per_epoch(n: int, batch_size: int) -> int:
    """Batches per epoch of the trainer's plain loader (it drops the last partial batch when
    there are at least two full ones)."""
    return n // batch_size if n >= 2 * batch_size else math.ceil(n / batch_size)


def mixed_steps_per_epoch(n_real: int, n_extra: int, batch_size: int, ratio: float) -> int:
    """Batches per epoch of `--extra-train` at share `ratio`: the trainer's own sampler, counted."""
    return len(extra.MixedBatchSampler(n_real, n_extra, batch_size, ratio, drop_last=n_real >= 2 * batch_size))


def epochs_for(steps: float, per_epoch: int) -> int:
    """Whole epochs closest to `steps` optimisation steps (at least one)."""
    return max(1, int(round(steps / per_epoch)))


def val_every(per_epoch: int, steps: int = 50) -> int:
    """Validate every `steps` optimisation steps or the nearest whole epoch below (at least 1)."""
    return max(1, steps // per_epoch)


def check_views(data: str | Path, views: str | Path) -> SevenScenesReader:
    """The views' training split, after checking that it shares the recording's world frame and
    its camera (ConfigError naming the difference)."""
    extra.check_world_frames(data, [views])
    reader = SevenScenesReader(views, "train")
    if len(reader) == 0:
        raise ConfigError(f"--views {views}: its TrainSplit.txt lists no frame")
    got, want = read_rig(views), read_rig(data)
    if not same_rig(got, want):
        raise ConfigError(f"--views {views}: its camera ({got.width}x{got.height}, depth f {got.depth.fx:g}) is not "
                          f"the recording's ({want.width}x{want.height}, depth f {want.depth.fx:g}); render the "
                          "views in the recording's rig (simloc render --rig source, the default for a twin)")
    return reader


def same_rig(a, b, tol: float = 1e-9) -> bool:
    """Two CameraRigs with the same size, intrinsics, depth encoding and colour <- depth transform."""
    return ((a.width, a.height, a.depth, a.color, a.depth_scale, a.depth_invalid)
            == (b.width, b.height, b.depth, b.color, b.depth_scale, b.depth_invalid)
            and np.allclose(np.asarray(a.T_color_depth), np.asarray(b.T_color_depth), atol=tol, rtol=0))


def write_twin_data(data: str | Path, views: str | Path, out: str | Path, val_indices: list[int]) -> Path:
    """A dataset folder for training on the twin's views alone: `seq-01` (TrainSplit) links every
    training frame of `views`, `seq-02` (TestSplit) links frames `val_indices` of `data`'s
    training split (its held-out validation blocks), both renumbered from 0. camera.json is the
    views' (checked to be the recording's) and the manifest names the recording's world frame and
    where every frame came from. Kept as it is when it exists for the same inputs."""
    out = Path(out)
    views_reader = check_views(data, views)
    real = SevenScenesReader(data, "train")
    record = {"format": TWIN_DATA_FORMAT, "views": str(Path(views).resolve()), "data": str(Path(data).resolve()),
              "views_frames": len(views_reader), "validation_indices": [int(i) for i in val_indices],
              "validation_frames": [real.frames[i].name for i in val_indices]}
    man = out / "manifest.json"
    if man.is_file() and json.loads(man.read_text()).get("twin_only") == record:
        return out
    if out.exists():
        shutil.rmtree(out)
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    write_split(tmp / "TrainSplit.txt", [1])
    write_split(tmp / "TestSplit.txt", [2])
    for seq, refs in ((1, views_reader.frames), (2, [real.frames[i] for i in val_indices])):
        d = tmp / sequence_dir_name(seq)
        d.mkdir()
        for k, ref in enumerate(refs):
            for src in (ref.color_path, ref.depth_path, ref.pose_path):  # colour: .png or .jpg, as found
                os.symlink(src.resolve(), d / f"{frame_stem(k)}{src.name[len(ref.stem.name):]}")
    if (Path(views) / "camera.json").is_file():
        shutil.copyfile(Path(views) / "camera.json", tmp / "camera.json")
    atomic_write_json(tmp / "manifest.json", {"world_frame": world_frame_of(data), "twin_only": record})
    atomic_write_text(tmp / "README.txt", "Training on a twin's views alone: seq-01 = the views (training), "
                      "seq-02 = the real recording's held-out validation frames (its TestSplit, used only to "
                      "select best.pt). Symbolic links; made by fusionloc.experiments.real_variants.\n")
    os.replace(tmp, out)
    return out


def real_normalization(data: str | Path, train_indices: list[int]) -> dict:
    """The pose normalisation a `real` run fits on its training frames, as a dict."""
    reader = SevenScenesReader(data, "train").subset(train_indices)
    return PoseNormalization.fit(reader.poses[:, :3, 3]).to_dict()
