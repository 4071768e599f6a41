"""simloc export: a dataset in the 7-Scenes layout in the formats of ACE, DSAC*, TUM RGB-D, COLMAP, kapture."""

from __future__ import annotations

from simloc.commands._options import integer
from simloc.dataset.export import FORMATS, ExportConfig, export

NAME = "export"
ORDER = 45
HELP = "write a dataset in the layout of ACE, DSAC*, TUM RGB-D, COLMAP or kapture"
DESCRIPTION = (
    "Export a dataset in the 7-Scenes layout (simloc renders, twins' views, the real 7-Scenes) for other tools: "
    + "; ".join(f"{k}: {FORMATS[k].summary}" for k in sorted(FORMATS))
    + ". Depth is registered to the colour camera and poses are the colour camera's (kapture keeps the rig). "
    "See docs/export/ for each layout."
)


def add_arguments(p):
    p.add_argument("--data", required=True, help="scene folder in the 7-Scenes layout")
    p.add_argument("--format", required=True, metavar="FORMAT", help=f"one of {', '.join(sorted(FORMATS))}")
    p.add_argument("--out", required=True, help="output folder (empty, new, or an earlier export of this format)")
    p.add_argument("--split", choices=["train", "test", "all"], default="all", help="which frames to export")
    p.add_argument("--points-per-frame", type=integer(0, 100000), default=20,
                   help="colmap: pixels per frame sampled from depth into points3D.txt (0: empty)")
    p.add_argument("--workers", type=integer(1, 64), default=2, help="writer threads")
    p.add_argument("--resume", action="store_true", help="continue an interrupted export in --out")
    p.add_argument("--force", action="store_true", help="replace an earlier export of this format in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    info = export(ExportConfig(data=args.data, format=args.format, out=args.out, split=args.split,
                               force=args.force, resume=args.resume, workers=args.workers,
                               points_per_frame=args.points_per_frame, progress=not args.no_progress))
    print(f"wrote {args.out}: {info['format']} export of {info['frames']} frames "
          f"({info['written']} written, {info['skipped']} already there)")
    return 0
