"""Summaries of a dataset on disk: sequences, frames, valid-depth fraction, pose extent."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simloc.errors import SimlocError
from simloc.format import (
    SPLIT_FILES,
    DatasetFormatError,
    frame_stem,
    pose_indices,
    read_depth_png,
    read_pose,
    read_split,
    sequence_dir_name,
    sequence_numbers,
)
from simloc.format.manifest import read_manifest


def summarize(root: str | Path, depth_samples: int = 20) -> dict:
    """Sequences with frame counts and split, valid-depth fraction (sampled), pose extent."""
    root = Path(root)
    if not root.is_dir():
        raise SimlocError(f"{root}: no such dataset folder")
    manifest = read_manifest(root) if (root / "manifest.json").is_file() else {}
    seq_numbers = sequence_numbers(root)
    if not seq_numbers:
        raise SimlocError(f"{root}: no seq-XX folders, so not a 7-Scenes-layout dataset")
    splits = {}
    for key, name in SPLIT_FILES.items():
        if (root / name).is_file():
            for s in read_split(root / name):
                splits[s] = key
    seqs, positions, valid = [], [], []
    for k in seq_numbers:
        d = root / sequence_dir_name(k)
        idx = pose_indices(d)
        poses = [d / f"{frame_stem(i)}.pose.txt" for i in idx]
        contiguous = idx == list(range(len(idx)))
        T = np.stack([read_pose(p) for p in poses]) if poses else np.zeros((0, 4, 4))
        positions.append(T[:, :3, 3])
        pick = np.linspace(0, len(poses) - 1, min(depth_samples, len(poses))).astype(int) if poses else []
        v = []
        for j in pick:
            dp = poses[j].with_name(poses[j].name.replace(".pose.txt", ".depth.png"))
            try:
                v.append(float((read_depth_png(dp) > 0).mean()))
            except DatasetFormatError:
                v.append(float("nan"))
        valid += v
        path_len = float(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).sum()) if len(T) > 1 else 0.0
        seqs.append({"sequence": k, "split": splits.get(k, "-"), "frames": len(poses), "contiguous": contiguous,
                     "path_m": path_len, "valid_depth": float(np.nanmean(v)) if v else float("nan")})
    P = np.concatenate(positions) if positions else np.zeros((0, 3))
    expected = manifest.get("frames_per_sequence", {})
    for s in seqs:
        want = expected.get(str(s["sequence"]))
        s["complete"] = (want is None or want == s["frames"]) and s["contiguous"]
    return {
        "root": str(root),
        "scene": manifest.get("scene"),
        "sensor": (manifest.get("sensor") or {}).get("name"),
        "sequences": seqs,
        "frames": int(sum(s["frames"] for s in seqs)),
        "valid_depth": float(np.nanmean(valid)) if valid else float("nan"),
        "extent_min": P.min(0).tolist() if len(P) else None,
        "extent_max": P.max(0).tolist() if len(P) else None,
    }


def format_summary(s: dict) -> str:
    lines = [f"{s['root']}: scene {s['scene'] or '?'}, sensor {s['sensor'] or '?'}, {s['frames']} frames in "
             f"{len(s['sequences'])} sequences, valid depth {100 * s['valid_depth']:.1f} % (sampled)"]
    lines.append(f"{'sequence':<10}{'split':<7}{'frames':>7}{'path m':>9}{'valid %':>9}  status")
    for q in s["sequences"]:
        lines.append(f"seq-{q['sequence']:02d}    {q['split']:<7}{q['frames']:>7}{q['path_m']:>9.2f}"
                     f"{100 * q['valid_depth']:>9.1f}  {'complete' if q['complete'] else 'INCOMPLETE'}")
    if s["extent_min"]:
        lo, hi = s["extent_min"], s["extent_max"]
        axes = "  ".join(f"{a} {lo[i]:.2f}..{hi[i]:.2f}" for i, a in enumerate("xyz"))
        lines.append(f"camera positions: {axes} m")
    return "\n".join(lines)
