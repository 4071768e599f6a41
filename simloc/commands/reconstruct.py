"""simloc reconstruct: a digital twin (coloured mesh) of a dataset from its own RGB-D frames."""

from __future__ import annotations

from pathlib import Path

from simloc.dataset.reconstruct import DEFAULT_MAX_TRIANGLES, SPLITS, ReconstructConfig, reconstruct
from simloc.format.lock import acquire

NAME = "reconstruct"
ORDER = 15
HELP = "fuse a dataset's RGB-D frames into a coloured mesh (a digital twin) in its world frame"
DESCRIPTION = (
    "TSDF-fuse the depth frames of a 7-Scenes-layout dataset (the real 7-Scenes or a simloc render) at their "
    "poses (Open3D), colour the surface from the colour camera, and write a triangle mesh as PLY in the "
    "dataset's world frame, with TWIN.json beside it. `simloc render --scene TWIN.ply` then draws new views of it."
)


def add_arguments(p):
    p.add_argument("--data", required=True, help="dataset folder (TrainSplit.txt, TestSplit.txt, seq-XX/)")
    p.add_argument("--out", required=True, help="output mesh, e.g. twins/chess.ply (TWIN.json is written beside it)")
    p.add_argument("--split", choices=SPLITS, default="train", help="which sequences to fuse")
    p.add_argument("--voxel-size", type=float, default=0.01, help="TSDF voxel size, metres")
    p.add_argument("--trunc", type=float, default=0.04, help="TSDF truncation distance, metres")
    p.add_argument("--every", type=int, default=1, help="fuse every N-th frame of each sequence")
    p.add_argument("--max-depth", type=float, default=4.0, help="ignore depth beyond this, metres")
    p.add_argument("--max-triangles", type=int, default=DEFAULT_MAX_TRIANGLES,
                   help="decimate the mesh to at most this many triangles (quadric decimation; 0 = no limit)")
    p.add_argument("--force", action="store_true", help="replace an existing output mesh and TWIN.json")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    cfg = ReconstructConfig(data=args.data, out=args.out, split=args.split, voxel_size=args.voxel_size,
                            trunc=args.trunc, every=args.every, max_depth=args.max_depth,
                            max_triangles=args.max_triangles, force=args.force, progress=not args.no_progress)
    out = Path(args.out)
    # one writer per twin: a second reconstruct of the same mesh is refused while this one runs
    with acquire(out.parent, "simloc reconstruct --out", name=f".simloc-{out.name}.lock"):
        info = reconstruct(cfg)
    print(f"wrote {args.out}: {info['triangles']} triangles ({info['fused_triangles']} fused) from "
          f"{info['frames_used']} frames of the {cfg.split} split in {info['fuse_seconds']:.1f} s "
          f"({info['fuse_fps']:.1f} frames/s); world frame {info['world_frame']}")
    return 0
