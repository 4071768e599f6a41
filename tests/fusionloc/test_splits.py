"""The held-out validation split (fusionloc.training.splits): no overlap, gaps respected,
blocks spread along every sequence, deterministic, and a whole sequence held out only when
it covers the scene like the others. Readers are stand-ins (frames + poses), no files."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from fusionloc.data.reader import SevenScenesReader
from fusionloc.data.testing import look_at, tour_poses, write_box_dataset
from fusionloc.errors import ConfigError
from fusionloc.training.splits import block_layout, covered_share, split_heldout, validation_split


class _Reader(SimpleNamespace):
    def __len__(self):
        return len(self.frames)


def _reader(poses_by_seq: dict[int, np.ndarray]):
    frames, poses = [], []
    for s, P in poses_by_seq.items():
        for i, T in enumerate(P):
            frames.append(SimpleNamespace(sequence=s, index=i, name=f"seq-{s:02d}/frame-{i:06d}"))
            poses.append(T)
    return _Reader(frames=frames, poses=np.stack(poses))


def _tours(lengths: list[int], seed: int = 0) -> dict[int, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {s + 1: tour_poses(n, rng) for s, n in enumerate(lengths)}


def _roles(reader):
    """(sequence, frame number) of every frame of `reader`."""
    return np.array([f.sequence for f in reader.frames]), np.array([f.index for f in reader.frames])


@pytest.mark.parametrize("lengths,fraction", [([750, 750], 0.1), ([500], 0.1), ([40, 40], 0.1),
                                              ([12, 12], 0.25), ([301, 97], 0.15)])
def test_spread_blocks_no_overlap_gaps_and_spread(lengths, fraction):
    reader = _reader(_tours(lengths))
    train, val, info = split_heldout(reader, fraction)
    assert info["method"] == "spread_blocks"
    assert not set(train) & set(val) and len(set(train)) == len(train) and len(set(val)) == len(val)
    seq, pos = _roles(reader)
    for s, n in zip(sorted(set(seq)), lengths):
        lay = info["sequences"][str(s)]
        gap = lay["gap_frames"]
        tr = pos[[i for i in train if seq[i] == s]]
        va = pos[[i for i in val if seq[i] == s]]
        k = max(1, round(n * fraction))
        assert len(va) == k == sum(lay["block_frames"])
        # gaps respected: every validation frame is more than `gap` frames from every training frame
        assert gap >= max(lay["block_frames"]) >= 1
        assert np.abs(va[:, None] - tr[None]).min() > gap
        # spread: one block in each of len(blocks) equal stretches of the sequence
        nb = len(lay["blocks"])
        assert nb == min(5, k)
        for j, (a, b) in enumerate(lay["blocks"]):
            assert j * n / nb <= (a + b) / 2 < (j + 1) * n / nb, (j, a, b, n)
        # the unused gap frames are all within `gap` of a block
        unused = sorted(set(range(n)) - set(tr) - set(va))
        assert all(np.abs(np.asarray(u) - va).min() <= gap for u in unused)
        assert len(tr) >= n - 3 * k


def test_spread_blocks_cover_the_sequence_where_the_old_end_block_did_not():
    """The fault it fixes: with the old end block, validation and training lay in different
    stretches of the walk; now every fifth of the walk has validation and training frames."""
    n = 750
    reader = _reader(_tours([n, n]))
    train, val, _ = split_heldout(reader, 0.1)
    seq, pos = _roles(reader)
    for s in (1, 2):
        for j in range(5):
            lo, hi = j * n / 5, (j + 1) * n / 5
            assert any(lo <= pos[i] < hi for i in val if seq[i] == s)
            assert any(lo <= pos[i] < hi for i in train if seq[i] == s)
    # and validation frames lie near training frames (0.3 m, 30 deg) like test frames of a revisit
    assert covered_share(reader.poses[val], reader.poses[train]) > 0.9


def test_split_is_deterministic():
    reader = _reader(_tours([200, 180]))
    a, b = split_heldout(reader, 0.1), split_heldout(reader, 0.1)
    assert a[0] == b[0] and a[1] == b[1] and a[2] == b[2]
    # the limits thin after the split, evenly and reproducibly
    t1, v1, _ = validation_split(reader, "heldout", 0.1, 100, 10)
    t2, v2, _ = validation_split(reader, "heldout", 0.1, 100, 10)
    assert (t1, v1) == (t2, v2) and len(t1) == 100 and len(v1) == 10 and set(v1) <= set(a[1])


def test_too_short_a_sequence_fails_clearly():
    with pytest.raises(ConfigError, match="training sequence 1: a training sequence of 2 frames is too short"):
        split_heldout(_reader(_tours([2])), 0.1)
    with pytest.raises(ConfigError, match="too short to hold out 2 frames"):
        block_layout(3, 2, 5)


def test_short_sequences_get_fewer_blocks_then_one_end_block():
    """Where five spread blocks do not fit, fewer do; where no centred block fits, one block at
    the end with one gap before it (the validation frames are never next to a training frame)."""
    for n, k in [(14, 5), (7, 1), (3, 1), (30, 9)]:
        spans, gap = block_layout(n, k, 5)
        role = np.zeros(n, int)
        for a, b in spans:
            role[max(0, a - gap): min(n, b + gap)] = 1
        for a, b in spans:
            role[a:b] = 2
        assert (role == 2).sum() == k and (role == 0).any(), (n, k, spans, gap)
        for i in np.flatnonzero(role == 2):  # no training frame within the gap of a validation frame
            assert not (role[max(0, i - gap): i + gap + 1] == 0).any(), (n, k, spans)
    assert len(block_layout(14, 5, 5)[0]) < 5  # five did not fit
    assert block_layout(3, 1, 5) == ([(2, 3)], 1)  # the end block
    with pytest.raises(ConfigError, match="val_fraction must be in"):
        split_heldout(_reader(_tours([50])), 1.0)


def test_whole_sequence_when_it_covers_the_scene_like_the_others():
    reader = _reader(_tours([150, 150, 150]))
    train, val, info = split_heldout(reader, 0.1)
    seq = np.array([f.sequence for f in reader.frames])
    assert info["method"] == "sequence" and info["sequence"] == 3 and set(seq[val]) == {3}
    assert set(seq[train]) == {1, 2} and len(train) + len(val) == len(reader)
    assert all(c["covers"] > 0.5 for c in info["coverage"].values())


def test_no_whole_sequence_when_it_covers_only_part_of_the_scene():
    """The last sequence walks only a quarter of the tour: held out whole it would validate on
    one stretch, so the split falls back to spread blocks in every sequence."""
    tours = _tours([150, 150, 600])
    tours[3] = tours[3][:150]  # a quarter of the loop, at the same frame density
    reader = _reader(tours)
    train, val, info = split_heldout(reader, 0.1)
    assert info["method"] == "spread_blocks" and "does not cover the scene" in info["description"]
    assert info["coverage"]["3"]["covers"] < 0.5 < info["coverage"]["1"]["covers"]
    seq = np.array([f.sequence for f in reader.frames])
    assert set(seq[val]) == set(seq[train]) == {1, 2, 3}


def test_no_whole_sequence_when_it_looks_the_other_way():
    """Same positions, optical axes turned round: it covers no view of the others."""
    tours = _tours([150, 150, 150])
    flip = np.diag([-1.0, 1.0, -1.0, 1.0])  # 180 deg about the camera's y axis
    tours[3] = tours[3] @ flip
    _, _, info = split_heldout(_reader(tours), 0.1)
    assert info["method"] == "spread_blocks" and info["coverage"]["3"]["covers"] == 0.0


def test_covered_share_against_a_plain_loop():
    """covered_share against a plain double loop, on poses with tracked-estimate rotations
    (scaled by 1 + 3e-4, as real 7-Scenes poses are orthonormal only to about that)."""
    rng = np.random.default_rng(4)
    a = np.stack([look_at(rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3) + 5) for _ in range(60)])
    b = np.stack([look_at(rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3) + 5) for _ in range(70)])
    b[:, :3, :3] *= 1 + 3e-4
    want = []
    for Ta in a:
        ok = False
        for Tb in b:
            za, zb = Ta[:3, 2] / np.linalg.norm(Ta[:3, 2]), Tb[:3, 2] / np.linalg.norm(Tb[:3, 2])
            ang = np.degrees(np.arccos(np.clip(za @ zb, -1, 1)))
            ok |= np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]) <= 1.0 and ang <= 20
        want.append(ok)
    assert 0 < np.mean(want) < 1
    assert covered_share(a, b, 1.0, 20) == pytest.approx(np.mean(want))


def test_config_records_the_split(tmp_path):
    root = write_box_dataset(tmp_path / "two", train_sequences=2, frames=40)
    reader = SevenScenesReader(root, "train")
    train, val, info = split_heldout(reader, 0.1)
    assert len(val) == 8 and len(train) == 80 - 8 - 2 * 4 * 2
    assert {s: d["gap_frames"] for s, d in info["sequences"].items()} == {"1": 1, "2": 1}
