"""Checkpoints: everything needed to rebuild a model and map its outputs back to the
dataset's world frame (model name, model and data configs, pose normalisation), plus the
training state for --resume. Written atomically, read with torch.load(weights_only=True).
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import torch

from fusionloc.data.checks import RecordShapeError, check_checkpoint_dict, naming_path
from fusionloc.data.dataset import DataConfig
from fusionloc.data.poses import PoseNormalization
from fusionloc.errors import FusionlocError
from fusionloc.models import ModelConfig, PoseModel, build_model
from simloc.format import atomic_write_bytes

FORMAT = "fusionloc-checkpoint-1"


class CheckpointError(FusionlocError, ValueError):
    """A checkpoint is missing, corrupt, of another format or of another model."""


def save_checkpoint(path: str | os.PathLike, ckpt: dict) -> None:
    """Write `ckpt` (plain types and tensors only) so that `path` is either the old file or
    the complete new one."""
    buf = io.BytesIO()
    torch.save({"format": FORMAT, **ckpt}, buf)
    with naming_path(path, "write checkpoint"):  # e.g. disk full: say which file
        atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | os.PathLike, expect_model: str | None = None) -> dict:
    """Read a checkpoint written by `save_checkpoint` (weights_only=True, onto the CPU).
    Raises CheckpointError naming the file when it is missing, corrupt, not a fusionloc
    checkpoint, or (with expect_model) of another model."""
    path = Path(path)
    if path.is_dir():
        inside = [p.name for p in (path / "best.pt", path / "last.pt") if p.is_file()]
        hint = f"; pass {path / inside[0]}" if inside else ""
        raise CheckpointError(f"{path}: is a folder, not a checkpoint file{hint}")
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(
            f"{path}: cannot read checkpoint (corrupt or not a torch file: {type(e).__name__})"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a fusionloc checkpoint (expected format {FORMAT})")
    for key in ("model", "model_config", "data_config", "normalization", "state_dict"):
        if key not in ckpt:
            raise CheckpointError(f"{path}: checkpoint lacks {key!r}")
    try:
        check_checkpoint_dict(ckpt, str(path))
    except RecordShapeError as e:
        raise CheckpointError(str(e)) from None
    if expect_model is not None and ckpt["model"] != expect_model:
        raise CheckpointError(
            f"{path}: checkpoint is of model {ckpt['model']!r}, but {expect_model!r} was asked for"
        )
    return ckpt


def model_from_checkpoint(ckpt: dict, source: str = "checkpoint") -> PoseModel:
    """Rebuild the model (no pretrained download: the weights come from the checkpoint)."""
    try:
        cfg = ModelConfig.from_dict(ckpt["model_config"])
    except (TypeError, ValueError, KeyError) as e:
        raise CheckpointError(f"{source}: field 'model_config' is malformed ({e})") from None
    cfg.pretrained = "none-quiet"
    model = build_model(ckpt["model"], cfg)
    try:
        model.load_state_dict(ckpt["state_dict"])
    except RuntimeError as e:
        raise CheckpointError(f"{source}: weights do not fit model {ckpt['model']!r}: {e}") from None
    return model


def configs_from_checkpoint(ckpt: dict, source: str = "checkpoint"
                            ) -> tuple[DataConfig, PoseNormalization]:
    try:
        return DataConfig.from_dict(ckpt["data_config"]), PoseNormalization.from_dict(
            ckpt["normalization"])
    except (TypeError, ValueError, KeyError, AttributeError) as e:
        raise CheckpointError(f"{source}: field 'data_config' is malformed ({e})") from None
