"""The 7-Scenes folder layout: scene folders, split files, `seq-XX` sequence folders and the
frames in them, named `frame-XXXXXX.<kind>`.

```
<scene>/TrainSplit.txt, TestSplit.txt    "sequenceN" per line (real files use CRLF)
<scene>/seq-01/frame-000000.pose.txt     + .color.png (or .jpg), .depth.png, ...
```

Every part of the project lists frames through `pose_indices` / `list_sequence_frames`:
a frame exists when its pose file does (simloc writes the pose file last).
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

from simloc.format.atomic import atomic_write_text
from simloc.format.errors import DatasetFormatError

log = logging.getLogger("simloc.format")

SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
COLOR_SUFFIXES = (".color.png", ".color.jpg")
_POSE_FILE = re.compile(r"^frame-(\d+)\.pose\.txt$")
_SEQ_DIR = re.compile(r"^seq-(\d+)$")


def sequence_dir_name(seq: int) -> str:
    """Folder name of sequence `seq` (1-based), e.g. 'seq-01'."""
    return f"seq-{seq:02d}"


def frame_stem(index: int) -> str:
    """File stem of frame `index` (0-based), e.g. 'frame-000000'."""
    return f"frame-{index:06d}"


_SPLIT_LINE = re.compile(r"^\s*sequence\s*(\d+)\s*$", re.IGNORECASE)


def read_split(path: str | os.PathLike) -> list[int]:
    """Sequence numbers listed in a TrainSplit.txt / TestSplit.txt ('sequenceN' per line)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetFormatError(f"{path}: split file not found") from None
    seqs = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        m = _SPLIT_LINE.match(line)
        if not m:
            raise DatasetFormatError(f"{path}:{n}: expected 'sequenceN', got {line.strip()!r}")
        seqs.append(int(m.group(1)))
    if not seqs:
        raise DatasetFormatError(f"{path}: split file lists no sequence")
    return seqs


def write_split(path: str | os.PathLike, sequences: list[int]) -> None:
    atomic_write_text(path, "".join(f"sequence{s}\n" for s in sequences))


def sequence_numbers(root: str | Path) -> list[int]:
    """Numbers of the `seq-XX` folders of a scene folder, sorted (whatever the split files say)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetFormatError(f"{root}: dataset folder not found")
    return sorted(int(m.group(1)) for p in root.iterdir() if p.is_dir() and (m := _SEQ_DIR.match(p.name)))


def pose_indices(seq_dir: str | Path) -> list[int]:
    """Frame indices of a sequence folder that have a pose file, sorted."""
    seq_dir = Path(seq_dir)
    if not seq_dir.is_dir():
        raise DatasetFormatError(f"{seq_dir}: sequence folder not found")
    return sorted(int(m.group(1)) for p in seq_dir.iterdir() if (m := _POSE_FILE.match(p.name)))


@dataclass(frozen=True)
class FrameRef:
    """Where one frame lives: sequence number, frame index and the file stem (no suffix)."""

    sequence: int
    index: int
    stem: Path  # .../seq-01/frame-000000

    @property
    def name(self) -> str:
        return f"{sequence_dir_name(self.sequence)}/{self.stem.name}"

    @property
    def pose_path(self) -> Path:
        return self.stem.with_name(self.stem.name + ".pose.txt")

    @property
    def depth_path(self) -> Path:
        return self.stem.with_name(self.stem.name + ".depth.png")

    @property
    def color_path(self) -> Path:
        for suf in COLOR_SUFFIXES:
            p = self.stem.with_name(self.stem.name + suf)
            if p.is_file():
                return p
        return self.stem.with_name(self.stem.name + COLOR_SUFFIXES[0])


def split_sequences(root: str | Path, split: str) -> list[int]:
    """Sequence numbers of `split` ('train', 'test' or 'all' = both) of a scene folder."""
    root = Path(root)
    if split == "all":
        # a dataset may hold one split only (a replayed trajectory is all test): 'all' is the union of
        # the split files that list a sequence, and fails only where neither does
        seqs = set()
        for name in SPLIT_FILES:
            path = root / SPLIT_FILES[name]
            if path.is_file() and path.read_text(encoding="utf-8").strip():
                seqs |= set(split_sequences(root, name))
        if not seqs:
            raise DatasetFormatError(f"{root}: neither {' nor '.join(SPLIT_FILES.values())} lists a sequence")
        return sorted(seqs)
    if split not in SPLIT_FILES:
        raise DatasetFormatError(f"unknown split {split!r}; expected one of train, test, all")
    path = root / SPLIT_FILES[split]
    if not path.is_file():
        raise DatasetFormatError(
            f"{path}: split file not found; the dataset at {root} has no '{split}' split"
        )
    return read_split(path)


def list_sequence_frames(seq_dir: Path, sequence: int, skip_bad: bool = False) -> list[FrameRef]:
    """Frames of one sequence folder, checked to be contiguous from frame-000000 and to have
    colour and depth files beside each pose file."""
    if not seq_dir.is_dir():
        raise DatasetFormatError(f"{seq_dir}: sequence folder not found")
    indices = pose_indices(seq_dir)
    if not indices:
        raise DatasetFormatError(f"{seq_dir}: no frame-XXXXXX.pose.txt files")
    refs = []
    present = set(indices)
    for i in range(indices[-1] + 1):
        ref = FrameRef(sequence, i, seq_dir / frame_stem(i))
        problem = None
        if i not in present:
            problem = f"{ref.pose_path}: pose file not found (frames must be contiguous from 0)"
        elif not ref.depth_path.is_file():
            problem = f"{ref.depth_path}: depth image not found"
        elif not ref.color_path.is_file():
            problem = f"{ref.color_path}: colour image not found"
        if problem:
            if not skip_bad:
                raise DatasetFormatError(problem)
            log.warning("skipping frame: %s", problem)
            continue
        refs.append(ref)
    return refs


def find_scenes(root: str | Path) -> list[Path]:
    """Scene folders under `root` (those holding a TrainSplit.txt), sorted by name; `root`
    itself when it is a scene."""
    root = Path(root)
    if (root / "TrainSplit.txt").is_file():
        return [root]
    if not root.is_dir():
        raise DatasetFormatError(f"{root}: folder not found")
    scenes = sorted(p for p in root.iterdir() if (p / "TrainSplit.txt").is_file())
    if not scenes:
        raise DatasetFormatError(f"{root}: no scene folder (with TrainSplit.txt) found")
    return scenes
