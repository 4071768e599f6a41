"""The dataset format that simloc writes and fusionloc reads: the 7-Scenes layout, split and
pose files, depth and colour images, `camera.json`, and atomic writes.

This package and `simloc.geometry` are the only parts of simloc that fusionloc imports.
"""

from simloc.format.atomic import atomic_write_bytes, atomic_write_json, atomic_write_text
from simloc.format.camera import (
    SEVEN_SCENES_COLOR_F,
    SEVEN_SCENES_DEPTH_F,
    SEVEN_SCENES_T_COLOR_DEPTH,
    CameraRig,
    PinholeIntrinsics,
    read_camera_json,
    read_rig,
    seven_scenes_T_color_depth,
    write_camera_json,
)
from simloc.format.errors import DatasetFormatError
from simloc.format.images import (
    DEPTH_INVALID,
    DEPTH_SCALE,
    decode_depth_mm,
    encode_depth_mm,
    encode_png,
    read_color,
    read_depth_png,
    write_color_png,
    write_depth_png,
)
from simloc.format.layout import (
    COLOR_SUFFIXES,
    SPLIT_FILES,
    FrameRef,
    find_scenes,
    frame_stem,
    list_sequence_frames,
    pose_indices,
    read_split,
    sequence_dir_name,
    sequence_numbers,
    split_sequences,
    write_split,
)
from simloc.format.manifest import manifest_or_none, world_frame_of
from simloc.format.poses import format_pose, parse_pose, read_pose, write_pose

__all__ = [
    "manifest_or_none",
    "COLOR_SUFFIXES", "DEPTH_INVALID", "DEPTH_SCALE", "SEVEN_SCENES_COLOR_F", "SEVEN_SCENES_DEPTH_F",
    "SEVEN_SCENES_T_COLOR_DEPTH", "SPLIT_FILES", "CameraRig", "DatasetFormatError", "FrameRef", "PinholeIntrinsics",
    "atomic_write_bytes", "atomic_write_json", "atomic_write_text", "decode_depth_mm", "encode_depth_mm",
    "encode_png", "find_scenes", "format_pose", "frame_stem", "list_sequence_frames", "parse_pose", "pose_indices",
    "read_camera_json", "read_color", "read_depth_png", "read_pose", "read_rig", "read_split",
    "sequence_dir_name", "sequence_numbers", "seven_scenes_T_color_depth", "split_sequences", "world_frame_of",
    "write_camera_json", "write_color_png", "write_depth_png", "write_pose", "write_split",
]
