"""`manifest.json`: what simloc wrote into a dataset folder (scene, sensor, seed, sequences and
their frame counts, whether the run completed), read back with its shape checked, and the files
it accounts for (what `simloc render --force` may remove, and nothing else); and the identity of
a dataset's world frame (`world_frame_of`).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from simloc.format.errors import DatasetFormatError
from simloc.format.layout import frame_stem, sequence_dir_name
from simloc.format.validate import MapOf, check_shape, read_json

MANIFEST = "manifest.json"
TOP_FILES = ("TrainSplit.txt", "TestSplit.txt", "camera.json", MANIFEST, "free-space.png")
FRAME_SUFFIXES = ("color.png", "depth.png", "depth.ideal.png", "material.png", "pose.txt")

MANIFEST_SHAPE = {
    "seed": int,
    "sequences": [int],
    "frames_per_sequence": MapOf(int),
    "complete?": bool,
    "fps?": float,
    "sensor?": (dict, None),
    "scene?": (str, None),
    "train_sequences?": [int],
    "test_sequences?": [int],
    "rendered_sequences?": [int],
}


def check_manifest(m, path: str | os.PathLike) -> dict:
    """Check a manifest's shape, and that its frame counts cover its sequences; returns it."""
    check_shape(m, MANIFEST_SHAPE, path)
    for s in m["sequences"]:
        if str(s) not in m["frames_per_sequence"]:
            raise DatasetFormatError(f"{path}: field 'frames_per_sequence': no entry for sequence {s}")
    bad = [k for k, v in m["frames_per_sequence"].items() if not re.fullmatch(r"\d+", k) or v < 0]
    if bad:
        raise DatasetFormatError(f"{path}: field 'frames_per_sequence.{bad[0]}': expected a sequence number "
                                 f"with a non-negative frame count")
    return m


def read_manifest(root: str | os.PathLike, what: str = "a dataset written by simloc") -> dict:
    """The manifest of a dataset folder, shape-checked. Raises DatasetFormatError naming the field."""
    path = Path(root) / MANIFEST
    return check_manifest(read_json(path, dict, what), path)


def manifest_files(root: str | os.PathLike, m: dict) -> tuple[list[Path], list[Path]]:
    """(files, folders) a manifest accounts for in `root`: the top-level files, and every frame file
    and leftover temporary file of its sequences. Files that do not exist are left out."""
    root = Path(root)
    files = [root / n for n in TOP_FILES if (root / n).is_file()]
    folders = []
    for s in m["sequences"]:
        d = root / sequence_dir_name(int(s))
        if not d.is_dir():
            continue
        folders.append(d)
        n = int(m["frames_per_sequence"][str(s)])
        stems = {frame_stem(i) for i in range(n)}
        for p in d.iterdir():
            stem, _, suffix = p.name.partition(".")
            if p.is_file() and stem in stems and suffix in FRAME_SUFFIXES:
                files.append(p)
            elif p.is_file() and p.name.startswith(".frame-") and p.name.endswith(".tmp"):
                files.append(p)
    return files, folders


# ---------------------------------------------------------------- world frames
#
# Poses of two datasets can be mixed (one model trained on both) only when they share a world
# frame. `world_frame_of(root)` names the frame a dataset's poses are given in:
# - a manifest's own `world_frame` key (renders of a digital twin carry their source's);
# - a simloc render of a scene: `scene:<name>@<digest of the scene file>` (the scene's frame);
# - a folder without a manifest (the real 7-Scenes): `folder:<folder name>`, e.g. `folder:chess`.


def manifest_or_none(root: str | os.PathLike) -> dict | None:
    """A dataset folder's manifest.json as written (not shape-checked), or None when it has none."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetFormatError(f"{path}: cannot parse manifest ({e})") from None
    if not isinstance(d, dict):
        raise DatasetFormatError(f"{path}: expected a JSON object, got {type(d).__name__}")
    return d


def world_frame_from_manifest(manifest: dict | None, root: str | os.PathLike) -> str:
    """The world-frame identity of a dataset with this manifest (None: no manifest) at `root`."""
    if manifest is not None:
        wf = manifest.get("world_frame")
        if isinstance(wf, str) and wf:
            return wf
        if manifest.get("scene"):
            return f"scene:{manifest['scene']}@{manifest.get('scene_digest', '')}"
    return f"folder:{Path(root).resolve().name}"


def world_frame_of(root: str | os.PathLike) -> str:
    """The identity of the world frame that a dataset's poses are given in (see above)."""
    return world_frame_from_manifest(manifest_or_none(root), root)
