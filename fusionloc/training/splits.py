"""The validation set that picks `best.pt`: never the test split unless asked for.

`heldout` (the default) takes it from the training split, far from the frames kept for
training: a whole training sequence when there are three or more, else one block at the end
of each sequence, with a gap of as many frames before it that neither set uses, so that no
validation frame is within `gap` frames (in time) of a training frame. Frames a few
centimetres from a training frame would make a weak validation set.
"""

from __future__ import annotations

import numpy as np

from fusionloc.data.reader import SevenScenesReader
from fusionloc.errors import ConfigError

VAL_SPLITS = ("heldout", "test")


def evenly_spaced(indices: list[int], limit: int | None) -> list[int]:
    """At most `limit` of `indices`, evenly spaced (all of them when limit is None)."""
    if limit is None or limit >= len(indices):
        return list(indices)
    sel = np.linspace(0, len(indices) - 1, limit).round().astype(int)
    return [indices[i] for i in sel]


def split_heldout(reader: SevenScenesReader, fraction: float) -> tuple[list[int], list[int], dict]:
    """Indices (train, val) into `reader` and a description of the split (for config.json).

    Three or more training sequences: the last one is the validation set (`fraction` is not
    used). One or two: in each sequence the last k = round(fraction * n) frames (at least 1)
    are validation and the k frames before them are left out, so every validation frame is
    more than k frames from every training frame. Raises ConfigError when a sequence is too
    short to give training frames.
    """
    if not 0.0 < fraction < 1.0:
        raise ConfigError(f"val_fraction must be in (0, 1), got {fraction}")
    by_seq: dict[int, list[int]] = {}
    for i, ref in enumerate(reader.frames):
        by_seq.setdefault(ref.sequence, []).append(i)
    seqs = sorted(by_seq)
    if len(seqs) >= 3:
        held = seqs[-1]
        train = [i for s in seqs[:-1] for i in by_seq[s]]
        return train, list(by_seq[held]), {
            "method": "sequence", "sequence": held, "train_sequences": seqs[:-1],
            "description": f"training sequence {held} held out whole"}
    train, val, gaps = [], [], {}
    for s in seqs:
        idx = by_seq[s]
        k = max(1, int(round(len(idx) * fraction)))
        if len(idx) < 2 * k + 1:
            raise ConfigError(
                f"training sequence {s} has {len(idx)} frames: too few to hold out {k} with a "
                f"gap of {k} (--val-fraction {fraction}); use --val-split test or more frames")
        train += idx[: len(idx) - 2 * k]
        val += idx[len(idx) - k:]
        gaps[s] = k
    return train, val, {
        "method": "blocks", "block_frames": gaps, "gap_frames": gaps,
        "description": "the last block of each training sequence, after a gap of as many "
                       "frames that neither set uses"}


def validation_split(reader: SevenScenesReader, val_split: str, fraction: float,
                     max_train: int | None, max_val: int | None
                     ) -> tuple[list[int], list[int] | None, dict]:
    """(train indices, heldout val indices or None for the test split, description).

    The limits take evenly spaced frames after the split, so a held-out sequence is not thinned
    before it is chosen."""
    if val_split not in VAL_SPLITS:
        raise ConfigError(f"unknown validation split {val_split!r}; expected one of {VAL_SPLITS}")
    all_idx = list(range(len(reader)))
    if val_split == "test":
        return evenly_spaced(all_idx, max_train), None, {
            "method": "test", "description": "the test split (best.pt is selected on the "
                                             "frames it is then evaluated on)"}
    train, val, info = split_heldout(reader, fraction)
    return evenly_spaced(train, max_train), evenly_spaced(val, max_val), info
