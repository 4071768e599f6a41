"""What an export reads from a dataset in the 7-Scenes layout: the frames of the asked split, each
with its colour file, its depth registered to the colour camera, the depth its scene coordinates
come from, and the colour camera's pose.

Every export describes the *colour* camera: depth is registered to it (unchanged for registered
rigs) and its pose is T_world_color = T_world_depth @ inv(T_color_depth) (7-Scenes poses follow the
depth camera; for registered rigs the two are the same). Scene coordinates come from the noise-free
`depth.ideal.png` where simloc wrote one (exact up to its 1 mm quantisation), else from `depth.png`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simloc.dataset.export.registration import register_depth
from simloc.errors import SimlocError
from simloc.format import (
    CameraRig,
    DatasetFormatError,
    FrameRef,
    frame_stem,
    pose_indices,
    read_color,
    read_depth_png,
    read_pose,
    read_rig,
    sequence_dir_name,
    split_sequences,
)
from simloc.format.tum import dataset_fps, frame_timestamps
from simloc.geometry import invert_rigid

SPLITS = ("train", "test", "all")


@dataclass(frozen=True)
class ExportFrame:
    """One frame to export: which split it belongs to, where it lives, its names and timestamp."""

    split: str  # "train" or "test"
    ref: FrameRef
    timestamp: float  # seconds (simloc.format.tum.frame_timestamps)

    @property
    def flat_name(self) -> str:
        """'seq-01-frame-000000', the name ACE's and DSAC*'s 7-Scenes set-up gives a frame."""
        return f"{sequence_dir_name(self.ref.sequence)}-{self.ref.stem.name}"

    @property
    def color_suffix(self) -> str:
        return self.ref.color_path.suffix  # .png or .jpg

    @property
    def ideal_depth_path(self) -> Path:
        return self.ref.stem.with_name(self.ref.stem.name + ".depth.ideal.png")


class ExportSource:
    """A dataset folder opened for export: its rig, frame rate and the frames of `split`."""

    def __init__(self, root: str | Path, split: str, format_name: str, needs_depth: bool):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetFormatError(f"--data {self.root}: dataset folder not found")
        if split not in SPLITS:
            raise SimlocError(f"--split {split!r}: expected one of {', '.join(SPLITS)}")
        self.rig: CameraRig = read_rig(self.root)
        self.fps = dataset_fps(self.root)
        self.T_depth_color = invert_rigid(np.asarray(self.rig.T_color_depth, np.float64))
        parts = ("train", "test") if split == "all" else (split,)
        self.frames: list[ExportFrame] = []
        for part in parts:
            for seq in split_sequences(self.root, part):
                self.frames += self._sequence(part, seq, format_name, needs_depth)
        if not self.frames:
            raise SimlocError(f"{self.root}: no frames in the {split} split")
        self.has_depth = all(f.ref.depth_path.is_file() for f in self.frames)
        self.has_ideal = all(f.ideal_depth_path.is_file() for f in self.frames)

    def _sequence(self, part: str, seq: int, format_name: str, needs_depth: bool) -> list[ExportFrame]:
        d = self.root / sequence_dir_name(seq)
        if not d.is_dir():
            raise DatasetFormatError(f"{d}: sequence folder not found (listed in the {part} split of {self.root})")
        indices = pose_indices(d)
        if not indices:
            raise DatasetFormatError(f"{d}: no frame-XXXXXX.pose.txt files")
        ts = frame_timestamps([seq] * len(indices), indices, self.fps)
        out = []
        for i, t in zip(indices, ts):
            ref = FrameRef(seq, i, d / frame_stem(i))
            if not ref.color_path.is_file():
                raise DatasetFormatError(f"{ref.color_path}: colour image not found")
            if needs_depth and not ref.depth_path.is_file():
                raise DatasetFormatError(f"{ref.depth_path}: depth image not found; --format {format_name} needs "
                                         f"depth for every frame (this dataset has none for {ref.name})")
            out.append(ExportFrame(part, ref, float(t)))
        return out

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the colour camera."""
        return self.rig.width, self.rig.height

    def T_world_color(self, frame: ExportFrame) -> np.ndarray:
        """(4, 4) camera-to-world pose of the colour camera of `frame`."""
        return read_pose(frame.ref.pose_path) @ self.T_depth_color

    def T_world_depth(self, frame: ExportFrame) -> np.ndarray:
        return read_pose(frame.ref.pose_path)

    def color_bytes(self, frame: ExportFrame) -> bytes:
        """The colour file as it is on disk (PNG or JPEG), copied without decoding."""
        return frame.ref.color_path.read_bytes()

    def color(self, frame: ExportFrame) -> np.ndarray:
        return read_color(frame.ref.color_path)

    def raw_depth(self, frame: ExportFrame) -> np.ndarray:
        """(H, W) float32 metres of the depth camera, 0 = invalid."""
        depth = read_depth_png(frame.ref.depth_path, self.rig.depth_scale)
        if depth.shape != (self.rig.height, self.rig.width):
            raise DatasetFormatError(f"{frame.ref.depth_path}: depth image is {depth.shape[1]}x{depth.shape[0]}, "
                                     f"expected {self.rig.width}x{self.rig.height} (camera.json)")
        return depth

    def depth(self, frame: ExportFrame) -> np.ndarray:
        """The sensor depth registered to the colour camera, (H, W) float32 metres, 0 = invalid."""
        return register_depth(self.raw_depth(frame), self.rig, (self.rig.height, self.rig.width))

    def coords_depth(self, frame: ExportFrame, registered_depth: np.ndarray | None = None) -> np.ndarray:
        """The depth scene coordinates come from (ideal where there is one), registered to colour."""
        if not self.has_ideal:
            return registered_depth if registered_depth is not None else self.depth(frame)
        ideal = read_depth_png(frame.ideal_depth_path, self.rig.depth_scale)
        return register_depth(ideal, self.rig, (self.rig.height, self.rig.width))

    @property
    def coords_from(self) -> str:
        return "depth.ideal.png" if self.has_ideal else "depth.png"
