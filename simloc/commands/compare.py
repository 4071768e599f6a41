"""simloc compare: a render (a digital twin drawn at a recording's poses) against the recording."""

from __future__ import annotations

from simloc.commands._options import number
from simloc.dataset.compare import CompareConfig, compare

NAME = "compare"
ORDER = 17
HELP = "compare a render with a recording frame by frame (matched by pose): coverage, depth error, holes, PSNR"
DESCRIPTION = (
    "Match every frame of --render to the frame of --data with the same pose and report coverage, depth error "
    "(median, 90 %, within 5 cm), hole rates and colour PSNR per frame and in summary: compare.json, compare.csv, "
    "compare.md and compare.png in --out. Typically --render is `simloc render --scene TWIN.ply --trajectory "
    "REAL/seq-XX --sensor ideal`."
)


def add_arguments(p):
    p.add_argument("--data", required=True, help="the recording (7-Scenes layout), e.g. the real frames")
    p.add_argument("--render", required=True, help="a render at (some of) the recording's poses")
    p.add_argument("--out", default=None, help="report folder (default: RENDER/compare)")
    p.add_argument("--pose-tol-m", type=number(0), default=0.005,
                   help="a render frame matches the recording's frame whose camera centre is nearest when it lies "
                        "within this many metres")
    p.add_argument("--pose-tol-deg", type=number(0, 180), default=0.5, help="... and its rotation within this")
    p.add_argument("--reference", choices=("depth", "ideal"), default="depth",
                   help="the recording's depth to compare with: depth.png (what the sensor measured) or "
                        "depth.ideal.png (a simloc render's noise-free depth)")
    p.add_argument("--no-figure", action="store_true", help="no compare.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def _mm(v) -> str:
    return "-" if v is None else f"{1000 * v:.1f} mm"


def run(args) -> int:
    cfg = CompareConfig(data=args.data, render=args.render, out=args.out, pose_tol_m=args.pose_tol_m,
                        pose_tol_deg=args.pose_tol_deg, reference=args.reference, figure=not args.no_figure,
                        progress=not args.no_progress)
    s = compare(cfg)
    print(f"compared {s['frames']} frames ({s['frames_unmatched']} of the render unmatched): coverage "
          f"{_pct(s['coverage_median'])}, depth error median {_mm(s['depth_error_median_m'])} / 90 % "
          f"{_mm(s['depth_error_p90_m'])}, within 5 cm {_pct(s['within_5cm'])}, holes: recording "
          f"{_pct(s['real_holes_median'])} render {_pct(s['render_holes_median'])}, colour PSNR "
          f"{'-' if s['colour_psnr_db_median'] is None else format(s['colour_psnr_db_median'], '.1f')} dB"
          + ("" if s["same_rig"] else " (the rigs differ: colour does not line up; render with --rig source)"))
    print(f"wrote {s['out']}/compare.{{json,csv,md{',png' if cfg.figure else ''}}}")
    return 0
