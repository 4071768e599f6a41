"""Training labels of a study (`--labels exact,drift:5cm,2deg`): exact poses, or poses corrupted
by slow, smooth drift along each training sequence, as 7-Scenes' two pseudo ground truths
(KinectFusion dSLAM and SfM) differ by a median of about 4.9 cm and 2 degrees per frame, drifting
along a sequence rather than offset rigidly (Brachmann et al., ICCV 2021).

A drift dataset is a copy of a condition's dataset made of links, where only the training
sequences' pose.txt files are replaced: the test poses stay exact, so a model trained on the
drifted labels is scored against the exact poses.

Drift of frame i of a sequence of n frames (world frame, T_world_cam = [R | t]):
t' = t + e(i), R' = Exp(w(i)) R, with e and w each a sum of four random sinusoids of 0.5, 1, 1.5
and 2 cycles per sequence, scaled so that the median |e| is the translation and the median |w|
the rotation asked for. Seeded by (seed, sequence): the same labels for every model and seed.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusionloc.errors import ConfigError
from simloc.format import (
    atomic_write_json,
    read_pose,
    read_split,
    sequence_dir_name,
    split_sequences,
    world_frame_of,
    write_pose,
)


@dataclass(frozen=True)
class LabelCondition:
    label: str  # as written: 'exact' or 'drift:5cm,2deg'
    drift_m: float = 0.0
    drift_deg: float = 0.0

    @property
    def exact(self) -> bool:
        return self.drift_m == 0 and self.drift_deg == 0

    @property
    def slug(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.=-]+", "_", self.label.replace(":", "_").replace(",", "_"))


_LEN = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def parse_labels(text: str) -> list[LabelCondition]:
    """'exact,drift:5cm,2deg' -> [exact, drift 0.05 m / 2 deg]; a token that starts with neither
    'exact' nor 'drift' continues the previous one ('2deg')."""
    groups: list[str] = []
    for tok in (t.strip() for t in text.split(",")):
        if not tok:
            continue
        if groups and not re.match(r"^(exact|drift)\b", tok):
            groups[-1] += "," + tok
        else:
            groups.append(tok)
    out = []
    for g in groups:
        if g == "exact":
            out.append(LabelCondition("exact"))
            continue
        num = r"([0-9]+(?:\.[0-9]*)?|\.[0-9]+)"  # 5, 5., 5.5, .5 (not '.', not '1.2.3')
        m = re.fullmatch(rf"drift:\s*{num}\s*(mm|cm|m)\s*,\s*{num}\s*deg", g)
        if not m:
            raise ConfigError(f"--labels {g!r}: expected 'exact' or 'drift:<N>cm,<M>deg' (e.g. drift:5cm,2deg)")
        out.append(LabelCondition(g, float(m.group(1)) * _LEN[m.group(2)], float(m.group(3))))
    if not out:
        raise ConfigError("--labels: no label condition given")
    if len({c.slug for c in out}) != len(out):
        raise ConfigError(f"--labels {text!r}: label conditions repeat")
    return out


def _smooth_field(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) sum of sinusoids of 0.5-2 cycles per sequence with random amplitudes and phases."""
    s = np.arange(n) / max(n, 1)
    out = np.zeros((n, 3))
    for cycles in (0.5, 1.0, 1.5, 2.0):
        amp = rng.normal(size=3) / cycles
        phase = rng.uniform(0, 2 * np.pi, size=3)
        out += amp * np.sin(2 * np.pi * cycles * s[:, None] + phase)
    return out


def _scaled(v: np.ndarray, median: float) -> np.ndarray:
    m = np.median(np.linalg.norm(v, axis=1))
    return v * (median / m) if m > 0 else v


def _exp_so3(w: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(w)
    if a < 1e-15:
        return np.eye(3)
    k = w / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def drift_poses(T_world_cam: np.ndarray, drift_m: float, drift_deg: float, seed: int, sequence: int) -> np.ndarray:
    """(n, 4, 4) poses -> the same with smooth drift of median drift_m metres and drift_deg degrees."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    n = len(T)
    rng = np.random.default_rng([int(seed), int(sequence), 14])
    e = _scaled(_smooth_field(n, rng), drift_m)
    w = _scaled(_smooth_field(n, rng), np.radians(drift_deg))
    out = T.copy()
    for i in range(n):
        out[i, :3, :3] = _exp_so3(w[i]) @ T[i, :3, :3]
        out[i, :3, 3] = T[i, :3, 3] + e[i]
    return out


def _link(src: Path, dst: Path) -> None:
    if dst.exists() or dst.is_symlink():
        return
    try:
        os.link(src, dst)
    except OSError:
        dst.symlink_to(src.resolve())


def make_label_dataset(src: Path, cond: LabelCondition, out: Path, seed: int = 0) -> Path:
    """`src` itself for exact labels; else a linked copy at `out` with drifted training poses."""
    if cond.exact:
        return src
    manifest = out / "manifest.json"
    if manifest.is_file() and json.loads(manifest.read_text()).get("complete"):
        return out
    out.mkdir(parents=True, exist_ok=True)
    train = set(read_split(src / "TrainSplit.txt"))
    for item in sorted(src.iterdir()):
        if item.is_file() and item.name != "manifest.json":
            _link(item, out / item.name)
    for seq_dir in sorted(p for p in src.glob("seq-*") if p.is_dir()):
        s = int(seq_dir.name.split("-")[1])
        dst_dir = out / seq_dir.name
        dst_dir.mkdir(exist_ok=True)
        poses = sorted(seq_dir.glob("frame-*.pose.txt"))
        for f in seq_dir.iterdir():
            if not f.name.endswith(".pose.txt") or s not in train:
                _link(f, dst_dir / f.name)
        if s in train and poses:
            drifted = drift_poses(np.stack([read_pose(p) for p in poses]), cond.drift_m, cond.drift_deg, seed, s)
            for p, T in zip(poses, drifted):
                write_pose(dst_dir / p.name, T)
    if (src / "manifest.json").is_file():
        m = json.loads((src / "manifest.json").read_text())
    else:  # a recording without one (the real 7-Scenes): the drifted copy keeps its world frame
        seqs = split_sequences(src, "all")
        m = {"seed": 0, "sequences": seqs, "scene": src.resolve().name, "world_frame": world_frame_of(src),
             "frames_per_sequence": {str(s): len(list((src / sequence_dir_name(s)).glob("frame-*.pose.txt")))
                                     for s in seqs}}
    m["labels"] = {"train": cond.label, "test": "exact", "drift_m": cond.drift_m, "drift_deg": cond.drift_deg,
                   "seed": seed, "model": "fusionloc.experiments.labels.drift_poses"}
    m["labels_from"] = str(src.resolve())
    m["complete"] = True
    atomic_write_json(manifest, m)
    return out
