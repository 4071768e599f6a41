"""How close do new views bring the training poses to the test poses?

    python examples/free_space_coverage.py --data REAL --views VIEWS --out docs/real/views

For every pose of REAL's test split: the distance to the nearest training pose, and to the nearest
training pose or view of VIEWS (a `simloc render --poses free-space` folder, or any render in REAL's
world frame), in the project's pose distance (metres between camera centres + 1 m per 30 degrees
between view directions; `simloc.render.free_views.pose_distance`) and in position alone. The test
poses are read here, for this measurement only: the planner never reads them. Writes
OUT/coverage.{json,md} and OUT/coverage.png (the distributions, test pose by test pose).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from simloc.format import (  # noqa: E402
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    list_sequence_frames,
    read_pose,
    sequence_dir_name,
    sequence_numbers,
    split_sequences,
)
from simloc.render.free_views import nearest_pose_distance  # noqa: E402


def poses_of(root: Path, seqs) -> np.ndarray:
    out = []
    for s in seqs:
        out += [read_pose(r.pose_path) for r in list_sequence_frames(root / sequence_dir_name(s), s)]
    return np.stack(out)


def nearest_position(Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(R[:, :3, 3]).query(Q[:, :3, 3])[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="the recording (7-Scenes layout with TrainSplit/TestSplit)")
    ap.add_argument("--views", required=True, help="new views in the recording's world frame")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    data, views, out = Path(a.data), Path(a.views), Path(a.out)
    train, test = poses_of(data, split_sequences(data, "train")), poses_of(data, split_sequences(data, "test"))
    V = poses_of(views, sequence_numbers(views))
    both = np.concatenate([train, V])
    d_train, d_both = nearest_pose_distance(test, train), nearest_pose_distance(test, both)
    p_train, p_both = nearest_position(test, train), nearest_position(test, both)
    res = {
        "data": str(data.resolve()), "views": str(views.resolve()), "train_poses": len(train),
        "test_poses": len(test), "views_count": len(V),
        "pose_distance_median_train": float(np.median(d_train)),
        "pose_distance_median_train_or_view": float(np.median(d_both)),
        "pose_distance_cut": float(1 - np.median(d_both) / np.median(d_train)),
        "position_median_train_m": float(np.median(p_train)),
        "position_median_train_or_view_m": float(np.median(p_both)),
        "position_cut": float(1 - np.median(p_both) / np.median(p_train)),
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "coverage.json", res)
    md = [f"Test poses: {len(test)} (the test split of {data.name}); training poses: {len(train)}; "
          f"new views: {len(V)} ({views.name}).", "",
          "| median distance from a test pose to the nearest ... | training pose | training pose or view | cut |",
          "|---|---|---|---|",
          f"| pose distance (m + 1 m per 30 deg) | {res['pose_distance_median_train']:.3f} | "
          f"{res['pose_distance_median_train_or_view']:.3f} | {100 * res['pose_distance_cut']:.0f} % |",
          f"| position only (m) | {res['position_median_train_m']:.3f} | "
          f"{res['position_median_train_or_view_m']:.3f} | {100 * res['position_cut']:.0f} % |"]
    atomic_write_text(out / "coverage.md", "\n".join(md) + "\n")

    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for a_, (x, y, label) in zip(ax, ((d_train, d_both, "pose distance (m + 1 m per 30 deg)"),
                                      (p_train, p_both, "position distance (m)"))):
        a_.plot(np.arange(len(x)), x, "-", lw=1, label=f"nearest training pose (median {np.median(x):.2f})")
        a_.plot(np.arange(len(y)), y, "-", lw=1, label=f"nearest training pose or view (median {np.median(y):.2f})")
        a_.set_xlabel("test frame (in recording order)")
        a_.set_ylabel(label)
        a_.grid(alpha=0.3)
        a_.legend(fontsize=8)
    fig.suptitle(f"{data.name}: test poses against {len(train)} training poses and {len(V)} free-space views")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(out / "coverage.png", buf.getvalue())
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
