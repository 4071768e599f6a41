"""`manifest.json`: what simloc wrote into a dataset folder (scene, sensor, seed, sequences and
their frame counts, whether the run completed), read back with its shape checked, and the files
it accounts for (what `simloc render --force` may remove, and nothing else).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from simloc.format.errors import DatasetFormatError
from simloc.format.layout import frame_stem, sequence_dir_name
from simloc.format.validate import MapOf, check_shape, read_json

MANIFEST = "manifest.json"
TOP_FILES = ("TrainSplit.txt", "TestSplit.txt", "camera.json", MANIFEST)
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
