"""Reading and writing given camera trajectories, for replaying them through a scene
(`simloc render --trajectory PATH`).

Two formats, both camera-to-world with an OpenCV camera (x right, y down, z forward):
- a 7-Scenes sequence folder: `frame-XXXXXX.pose.txt` files, 4x4 matrices (tabs, commas or
  spaces; CRLF or LF), read in frame order; or a 7-Scenes scene folder with `seq-XX` folders
  (every sequence replayed, its TrainSplit.txt / TestSplit.txt kept when present);
- a TUM RGB-D trajectory file: one `timestamp tx ty tz qx qy qz qw` line per pose, `#` comments;
- a COLMAP `images.txt` (a file whose name ends in `images.txt`): world-to-camera
  `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` lines, inverted, in the order of the image names
  (what `simloc export --format colmap` writes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simloc.dataset.export.colmap import read_colmap_images
from simloc.errors import SimlocError
from simloc.format import (
    DatasetFormatError,
    frame_stem,
    pose_indices,
    read_pose,
    read_split,
    sequence_dir_name,
    sequence_numbers,
    tum,
)
from simloc.geometry import axis_angle_to_rotation
from simloc.render.trajectory import SequencePlan


class TrajectoryError(SimlocError):
    """A trajectory file or folder is missing, malformed or empty."""


@dataclass
class Trajectory:
    """T_world_cam: (N, 4, 4) float64 camera-to-world poses; timestamps: (N,) seconds or None."""

    T_world_cam: np.ndarray
    timestamps: np.ndarray | None = None
    source: str = ""


@dataclass
class Replay:
    """Sequences to render along given poses: {sequence number: Trajectory} and the test ones."""

    sequences: dict = field(default_factory=dict)
    test: list = field(default_factory=list)
    alignment: np.ndarray | None = None  # (4, 4) T_scene_given applied to every pose, when aligned


def read_sevenscenes_sequence(folder: str | Path) -> Trajectory:
    """The pose files of a 7-Scenes sequence folder, in frame-number order."""
    folder = Path(folder)
    indices = pose_indices(folder)
    if not indices:
        raise TrajectoryError(f"{folder}: no frame-XXXXXX.pose.txt files in this folder (expected a 7-Scenes "
                              f"sequence folder such as chess/seq-01)")
    try:
        T = np.stack([read_pose(folder / f"{frame_stem(i)}.pose.txt") for i in indices])
    except DatasetFormatError as e:
        raise TrajectoryError(str(e)) from None
    return Trajectory(T, None, str(folder))


def read_tum(path: str | Path) -> Trajectory:
    """A TUM trajectory file: `timestamp tx ty tz qx qy qz qw` per line (camera-to-world),
    parsed by `simloc.format.tum.parse_tum`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise TrajectoryError(f"{path}: cannot read trajectory file ({e})") from None
    try:
        timestamps, T = tum.parse_tum(text, str(path))
    except DatasetFormatError as e:
        raise TrajectoryError(str(e)) from None
    return Trajectory(T, timestamps, str(path))


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """Write poses as a TUM trajectory file (timestamps at 30 frames/s when not given), atomically
    through `simloc.format.tum.write_tum`."""
    T = np.asarray(traj.T_world_cam, np.float64)
    ts = traj.timestamps if traj.timestamps is not None else np.arange(len(T)) / 30.0
    tum.write_tum(path, ts, T)


def read_colmap(path: str | Path) -> Trajectory:
    """A COLMAP images.txt: the camera-to-world poses of its images, in image-name order."""
    try:
        images = read_colmap_images(path)
    except SimlocError as e:
        raise TrajectoryError(str(e)) from None
    return Trajectory(np.stack([T for _, T in images]), None, str(path))


def read_trajectory(path: str | Path) -> Trajectory:
    """One trajectory: a 7-Scenes sequence folder, a COLMAP images.txt or a TUM file."""
    path = Path(path)
    if path.is_dir():
        return read_sevenscenes_sequence(path)
    if path.is_file():
        return read_colmap(path) if path.name.endswith("images.txt") else read_tum(path)
    raise TrajectoryError(f"{path}: trajectory not found (expected a 7-Scenes sequence folder, a COLMAP "
                          f"images.txt or a TUM file)")


def load_replay(paths: list[str]) -> Replay:
    """Sequences from --trajectory paths, numbered 1.. in order (a 7-Scenes scene folder keeps its
    own sequence numbers and splits).

    Split: a scene folder's TestSplit.txt when it has one; one trajectory is a test sequence
    (a replayed path usually evaluates a model trained elsewhere); of K >= 2, the last one is.
    """
    rep = Replay()
    scene_split = None
    for p in paths:
        p = Path(p)
        seqs = [(k, p / sequence_dir_name(k)) for k in sequence_numbers(p)] if p.is_dir() else []
        if seqs:
            if len(paths) > 1:
                raise TrajectoryError(f"{p}: a 7-Scenes scene folder must be the only --trajectory")
            for k, d in seqs:
                rep.sequences[k] = read_sevenscenes_sequence(d)
            if (p / "TestSplit.txt").is_file():
                try:
                    scene_split = [k for k in read_split(p / "TestSplit.txt") if k in rep.sequences]
                except DatasetFormatError as e:
                    raise TrajectoryError(str(e)) from None
        else:
            rep.sequences[len(rep.sequences) + 1] = read_trajectory(p)
    ks = sorted(rep.sequences)
    rep.test = scene_split if scene_split else ([ks[-1]] if ks else [])
    return rep


def align_to_volume(T_world_cam: np.ndarray, volume_min, volume_max) -> np.ndarray:
    """A rigid transform (4, 4) that stands given poses upright in a scene and centres them in its
    camera volume.

    Handheld cameras are held with little roll, so the image's x axis (right) stays horizontal
    whatever the pitch: the given frame's up is the direction most orthogonal to all x axes (the
    smallest eigenvector of their scatter), on the side of the cameras' mean -y. When the x axes
    are nearly parallel (a path that never turns), the mean -y is used. Up is turned onto +z with
    the smallest rotation (no yaw is added), then the positions are moved so that the middle of
    their xy extent lies at the volume's xy centre and their median height at the volume's mid height.
    """
    T = np.asarray(T_world_cam, np.float64).reshape(-1, 4, 4)
    minus_y = -T[:, :3, 1].mean(axis=0)
    X = T[:, :3, 0]
    w, V = np.linalg.eigh(X.T @ X / len(X))
    up = V[:, 0] if w[1] > 0.05 else minus_y
    if np.dot(up, minus_y) < 0:
        up = -up
    n = np.linalg.norm(up)
    if n < 1e-6:
        raise TrajectoryError("--trajectory-align: the cameras' down axes cancel out; cannot tell up")
    up /= n
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(up, z), float(np.dot(up, z))
    s = float(np.linalg.norm(v))
    if s < 1e-9:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:  # about up x z, by the angle between them
        R = axis_angle_to_rotation(v / s * np.arctan2(s, c))
    P = T[:, :3, 3] @ R.T
    lo, hi = np.asarray(volume_min, float), np.asarray(volume_max, float)
    target = (lo + hi) / 2
    now = np.array([*(P[:, :2].min(0) + P[:, :2].max(0)) / 2, np.median(P[:, 2])])
    A = np.eye(4)
    A[:3, :3] = R
    A[:3, 3] = target - now
    return A


def replay_plans(replay: Replay, cfg, spec=None) -> list:
    """The render plan of a replay: one sequence per trajectory, all of its poses (aligned to the
    scene's camera volume first when cfg.trajectory_align)."""
    if cfg.frames is not None:
        raise SimlocError("--frames cannot be combined with --trajectory: every given pose is rendered")
    if cfg.sequences is not None or cfg.test_sequences is not None:
        raise SimlocError("--sequences/--test-sequences cannot be combined with --trajectory: "
                          "each trajectory is one sequence")
    if getattr(cfg, "trajectory_align", False):
        if spec is None or spec.camera is None:
            raise SimlocError("--trajectory-align needs a scene with a [camera] volume")
        allT = np.concatenate([t.T_world_cam for t in replay.sequences.values()])
        A = align_to_volume(allT, spec.camera.volume_min, spec.camera.volume_max)
        for t in replay.sequences.values():
            t.T_world_cam = A @ t.T_world_cam
        replay.alignment = A
    return [SequencePlan(k, len(replay.sequences[k].T_world_cam), "test" if k in replay.test else "train")
            for k in sorted(replay.sequences)]
