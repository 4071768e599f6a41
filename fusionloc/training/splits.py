"""The validation set that picks `best.pt`: never the test split unless asked for.

`heldout` (the default) takes it from the training split so that validation and training
cover the same space while no validation frame is within a few frames (in time) of a
training frame:

- `spread_blocks`: in every training sequence, `blocks` short blocks spread evenly along it,
  each with a gap on either side that neither set uses. Every stretch of a walk is then both
  trained on and validated, so the validation error measures what the test measures
  (interpolation between training views), not extrapolation to one stretch training never saw.
- `sequence`: with three or more training sequences, the last one held out whole, but only
  when it covers the scene like the others (`sequence_coverage`); otherwise spread blocks.

The split used is recorded in config.json under `validation`.
"""

from __future__ import annotations

import math

import numpy as np

from fusionloc.data.reader import SevenScenesReader
from fusionloc.errors import ConfigError
from simloc.geometry import optical_axes

VAL_SPLITS = ("heldout", "test")
VAL_BLOCKS = 5  # validation blocks per training sequence
COVER_RADIUS_M = 0.3  # a frame "covers" another within this distance ...
COVER_ANGLE_DEG = 30.0  # ... and this angle between their optical axes
COVER_RATIO = 0.8  # the held-out sequence's coverage against the other sequences' median
COVER_MAX_FRAMES = 600  # per sequence, evenly spaced, for the coverage measure


def evenly_spaced(indices: list[int], limit: int | None) -> list[int]:
    """At most `limit` of `indices`, evenly spaced (all of them when limit is None)."""
    if limit is None or limit >= len(indices):
        return list(indices)
    sel = np.linspace(0, len(indices) - 1, limit).round().astype(int)
    return [indices[i] for i in sel]


def _centred_blocks(n: int, k: int, nb: int) -> tuple[list[tuple[int, int]], int] | None:
    """k frames in nb blocks, block j centred in the j-th of nb equal stretches, with a gap of
    the longest block's length on each side; None when gaps overlap or no training frame is left."""
    sizes = [k // nb + (1 if j < k % nb else 0) for j in range(nb)]
    gap = max(sizes)
    out = []
    for j, b in enumerate(sizes):
        centre = (j + 0.5) * n / nb
        start = min(max(int(round(centre - b / 2)), 0), n - b)
        out.append((start, start + b))
    used = np.zeros(n, bool)
    for a, b in out:
        used[max(0, a - gap): min(n, b + gap)] = True
    overlap = any(out[j][1] + gap > out[j + 1][0] - gap for j in range(len(out) - 1))
    return None if overlap or used.all() else (out, gap)


def block_layout(n: int, k: int, blocks: int) -> tuple[list[tuple[int, int]], int]:
    """Validation blocks over positions 0..n-1 of one sequence: ([(start, stop), ...], gap).

    k validation frames in min(blocks, k) blocks of about k / blocks frames, block j centred
    in the j-th of as many equal stretches of the sequence; gap = the longest block's length,
    left out on each side of every block (where that side has frames). A sequence too short for
    that many blocks gets fewer; one too short to centre even one block (a few frames) gets one
    block at its end with one gap before it. Raises ConfigError when no training frame would be
    left even so."""
    for nb in range(max(1, min(blocks, k)), 0, -1):
        layout = _centred_blocks(n, k, nb)
        if layout is not None:
            return layout
    if n - 2 * k >= 1:
        return [(n - k, n)], k
    raise ConfigError(
        f"a training sequence of {n} frames is too short to hold out {k} frames with a gap of "
        f"{k} frames before them; use a smaller --val-fraction, --val-split test or more frames")


def covered_share(poses_a: np.ndarray, poses_b: np.ndarray, radius_m: float = COVER_RADIUS_M,
                  angle_deg: float = COVER_ANGLE_DEG) -> float:
    """Share of the poses `poses_a` (N, 4, 4) that have a pose of `poses_b` within radius_m
    and angle_deg (between optical axes)."""
    if len(poses_a) == 0 or len(poses_b) == 0:
        return 0.0
    ta, tb = poses_a[:, :3, 3], poses_b[:, :3, 3]
    za, zb = optical_axes(poses_a), optical_axes(poses_b)
    cos_min = math.cos(math.radians(angle_deg))
    hit = np.zeros(len(ta), bool)
    for s in range(0, len(ta), 256):
        d = np.linalg.norm(ta[s:s + 256, None] - tb[None], axis=2)
        c = za[s:s + 256] @ zb.T
        hit[s:s + 256] = ((d <= radius_m) & (c >= cos_min)).any(axis=1)
    return float(hit.mean())


def sequence_coverage(poses_by_seq: dict[int, np.ndarray]) -> dict[int, dict]:
    """Per sequence s: `covers` (share of the other sequences' frames that have a frame of s
    within COVER_RADIUS_M / COVER_ANGLE_DEG) and `covered` (share of s's frames that have a
    frame of another sequence within them)."""
    out = {}
    for s, p in poses_by_seq.items():
        rest = np.concatenate([q for t, q in poses_by_seq.items() if t != s])
        out[s] = {"covers": covered_share(rest, p), "covered": covered_share(p, rest)}
    return out


def _sequence_is_representative(reader: SevenScenesReader, by_seq: dict[int, list[int]]
                                ) -> tuple[bool, dict]:
    """Whether the last training sequence covers the scene like the others (both coverage
    shares at least COVER_RATIO times the others' median), and the numbers."""
    poses = {s: reader.poses[evenly_spaced(idx, COVER_MAX_FRAMES)] for s, idx in by_seq.items()}
    cov = sequence_coverage(poses)
    held = max(by_seq)
    others = [c for s, c in cov.items() if s != held]
    ok = all(cov[held][key] >= COVER_RATIO * float(np.median([c[key] for c in others]))
             for key in ("covers", "covered"))
    return ok, {"coverage": {str(s): {k: round(v, 4) for k, v in c.items()} for s, c in cov.items()},
                "coverage_rule": f"pose within {COVER_RADIUS_M} m and {COVER_ANGLE_DEG:g} deg; the "
                                 f"held-out sequence needs both shares >= {COVER_RATIO} x the "
                                 "other sequences' median"}


def split_heldout(reader: SevenScenesReader, fraction: float, blocks: int = VAL_BLOCKS
                  ) -> tuple[list[int], list[int], dict]:
    """Indices (train, val) into `reader` and a description of the split (for config.json).

    Three or more training sequences: the last one is the validation set when it covers the
    scene like the others (`fraction` is not used); otherwise, and with one or two: in each
    sequence of n frames, k = round(fraction * n) frames (at least 1) in `blocks` blocks
    spread along it (`block_layout`), each with a gap as long as the block on either side that
    neither set uses. Raises ConfigError when a sequence is too short to keep training frames.
    """
    if not 0.0 < fraction < 1.0:
        raise ConfigError(f"val_fraction must be in (0, 1), got {fraction}")
    if blocks < 1:
        raise ConfigError(f"validation blocks must be >= 1, got {blocks}")
    by_seq: dict[int, list[int]] = {}
    for i, ref in enumerate(reader.frames):
        by_seq.setdefault(ref.sequence, []).append(i)
    seqs = sorted(by_seq)
    coverage: dict = {}
    if len(seqs) >= 3:
        ok, coverage = _sequence_is_representative(reader, by_seq)
        if ok:
            held = seqs[-1]
            train = [i for s in seqs[:-1] for i in by_seq[s]]
            return train, list(by_seq[held]), {
                "method": "sequence", "sequence": held, "train_sequences": seqs[:-1], **coverage,
                "description": f"training sequence {held} held out whole (it covers the scene "
                               "like the others)"}
    train, val = [], []
    layout: dict[str, dict] = {}
    for s in seqs:
        idx = by_seq[s]
        k = max(1, int(round(len(idx) * fraction)))
        try:
            spans, gap = block_layout(len(idx), k, blocks)
        except ConfigError as e:
            raise ConfigError(f"training sequence {s}: {e}") from None
        role = np.zeros(len(idx), np.int8)  # 0 train, 1 gap, 2 validation
        for a, b in spans:
            role[max(0, a - gap): min(len(idx), b + gap)] = 1
        for a, b in spans:
            role[a:b] = 2
        train += [i for i, r in zip(idx, role) if r == 0]
        val += [i for i, r in zip(idx, role) if r == 2]
        layout[str(s)] = {"blocks": [[reader.frames[idx[a]].index, reader.frames[idx[b - 1]].index]
                                     for a, b in spans],
                          "block_frames": [b - a for a, b in spans], "gap_frames": gap}
    info = {"method": "spread_blocks", "fraction": fraction, "sequences": layout,
            "description": f"{blocks} blocks spread along each training sequence, each with a gap "
                           "as long as the block on either side that neither set uses"}
    if coverage:
        info.update(coverage)
        info["description"] += (f" (training sequence {seqs[-1]} does not cover the scene like the "
                                "others, so it is not held out whole)")
    return train, val, info


def validation_split(reader: SevenScenesReader, val_split: str, fraction: float,
                     max_train: int | None, max_val: int | None, test_is_validation: bool = False
                     ) -> tuple[list[int], list[int] | None, dict]:
    """(train indices, heldout val indices or None for the test split, description).

    The limits take evenly spaced frames after the split, so a held-out sequence is not thinned
    before it is chosen. test_is_validation: the dataset's test split holds held-out validation
    frames, not the frames the run is reported on (TrainConfig.test_split_is_validation)."""
    if val_split not in VAL_SPLITS:
        raise ConfigError(f"unknown validation split {val_split!r}; expected one of {VAL_SPLITS}")
    all_idx = list(range(len(reader)))
    if val_split == "test":
        description = ("the test split of --data, which holds held-out validation frames, not the frames "
                       "the run is reported on" if test_is_validation else
                       "the test split (best.pt is selected on the frames it is then evaluated on)")
        flag = {"test_split_is_validation": True} if test_is_validation else {}
        return evenly_spaced(all_idx, max_train), None, {"method": "test", **flag, "description": description}
    train, val, info = split_heldout(reader, fraction)
    return evenly_spaced(train, max_train), evenly_spaced(val, max_val), info
