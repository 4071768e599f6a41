"""The 7-Scenes dataset reader: splits, frame lists, poses, colour and depth, intrinsics.

Reads the real Microsoft 7-Scenes and simloc's output the same way (the format: docs/format.md). Pose files
may be tab- (with a trailing tab), comma- or space-separated, with CRLF and 3-digit
exponents; depth PNGs are uint16 millimetres with 0 and 65535 both invalid. Intrinsics come
from `camera.json` when present, else the 7-Scenes defaults (depth f = 585, colour f = 525,
depth not registered to colour). A missing or corrupt file raises `DatasetFormatError`
naming it; with `skip_bad=True` bad frames are dropped (or replaced at read time) with a
logged warning instead.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusionloc.errors import ConfigError
from simloc.format import (
    DatasetFormatError,
    FrameRef,
    list_sequence_frames,
    read_color,
    read_depth_png,
    read_pose,
    read_rig,
    sequence_dir_name,
    split_sequences,
)

log = logging.getLogger("fusionloc.data.reader")

@dataclass
class Frame:
    """One decoded frame. color: (H, W, 3) uint8 RGB; depth: (H, W) float32 metres,
    0 = invalid; T_world_cam: (4, 4) float64 camera-to-world (the depth camera)."""

    ref: FrameRef
    color: np.ndarray | None
    depth: np.ndarray | None
    T_world_cam: np.ndarray


class SevenScenesReader:
    """Frames of one scene folder and split, with all poses read up front.

    root: scene folder (TrainSplit.txt, TestSplit.txt, seq-XX/...). split: 'train', 'test'
    or 'all'. `load_color` / `load_depth` choose what `read(i)` decodes.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        skip_bad: bool = False,
        load_color: bool = True,
        load_depth: bool = True,
        max_frames: int | None = None,
    ):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetFormatError(f"{self.root}: dataset folder not found")
        self.split = split
        self.skip_bad = skip_bad
        self.load_color = load_color
        self.load_depth = load_depth
        self.rig = read_rig(self.root)
        self.sequences = split_sequences(self.root, split)
        refs: list[FrameRef] = []
        for s in self.sequences:
            refs += list_sequence_frames(self.root / sequence_dir_name(s), s, skip_bad)
        poses = []
        kept = []
        for ref in refs:
            try:
                poses.append(read_pose(ref.pose_path))
                kept.append(ref)
            except DatasetFormatError as e:
                if not skip_bad:
                    raise
                log.warning("skipping frame: %s", e)
        if max_frames is not None and max_frames < len(kept):
            # evenly spaced subset, deterministic
            sel = np.linspace(0, len(kept) - 1, max_frames).round().astype(int)
            kept = [kept[i] for i in sel]
            poses = [poses[i] for i in sel]
        if not kept:
            raise DatasetFormatError(f"{self.root}: split '{split}' has no readable frame")
        self.frames = kept
        self.poses = np.stack(poses)  # (N, 4, 4) T_world_cam

    def __len__(self) -> int:
        return len(self.frames)

    def subset(self, indices: list[int]) -> SevenScenesReader:
        """A reader over frames `indices` of this one (same root, rig and options)."""
        if not indices:
            raise ConfigError("subset of no frame")
        sub = object.__new__(SevenScenesReader)
        sub.__dict__.update(self.__dict__)
        sub.frames = [self.frames[i] for i in indices]
        sub.poses = self.poses[list(indices)]
        return sub

    def read(self, i: int) -> Frame:
        """Decode frame i. Raises DatasetFormatError naming a missing/corrupt file."""
        ref = self.frames[i]
        size = (self.rig.height, self.rig.width)
        color = read_color(ref.color_path) if self.load_color else None
        if color is not None and color.shape[:2] != size:
            raise DatasetFormatError(
                f"{ref.color_path}: colour image is {color.shape[1]}x{color.shape[0]}, camera says "
                f"{self.rig.width}x{self.rig.height} ({self._camera_source()}); colour and depth must "
                "be of that size"
            )
        depth = None
        if self.load_depth:
            depth = read_depth_png(ref.depth_path, scale=self.rig.depth_scale)
            if depth.shape != size:
                raise DatasetFormatError(
                    f"{ref.depth_path}: depth is {depth.shape[1]}x{depth.shape[0]}, camera says "
                    f"{self.rig.width}x{self.rig.height} ({self._camera_source()})"
                )
        return Frame(ref, color, depth, self.poses[i])

    def _camera_source(self) -> str:
        """Where the image size the frames must have comes from, for messages."""
        path = self.root / "camera.json"
        return str(path) if path.is_file() else "the 7-Scenes default, no camera.json"

    def read_or_neighbour(self, i: int) -> Frame:
        """`read(i)`, or with skip_bad the next frame that decodes (logged warning)."""
        if not self.skip_bad:
            return self.read(i)
        for k in range(len(self)):
            j = (i + k) % len(self)
            try:
                return self.read(j)
            except DatasetFormatError as e:
                log.warning("bad frame replaced by its neighbour: %s", e)
        raise DatasetFormatError(f"{self.root}: no frame of split '{self.split}' decodes")
