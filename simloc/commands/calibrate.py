"""`simloc calibrate`: compare the kinect_v1 model with real Kinect v1 frames (TUM, NYU), or measure
it against a real recording through the recording's twin and fit it (`--recording DIR`)."""

from __future__ import annotations

import json
from pathlib import Path

from simloc.commands._options import integer

NAME = "calibrate"
HELP = "measure real Kinect v1 frames and the kinect_v1 model side by side; write a figure"
DESCRIPTION = (
    "For each real Kinect v1 depth frame given (files or folders; a folder is searched for "
    "TUM_depth.png and NYU_depth.pgm in it and its subfolders; another .png is read as uint16 "
    "depth / --depth-scale, a .pgm as NYU Depth v2 raw disparity), rebuild the "
    "view's geometry from the frame, simulate kinect_v1 on it and print, side by side: the "
    "quantisation step at 1.5, 2.0, 2.6 and 3.2 m, the invalid-pixel fraction, holes near depth "
    "edges and the noise on planar patches. Writes a PNG of real and simulated depth crops and "
    "histograms. Exits 1 when a quantisation step is more than 15 %% off the real one. "
    "Example, on the TUM RGB-D frame committed with the tests: "
    "simloc calibrate tests/data/tum-kinect-v1 --figure cal.png. "
    "With --recording DIR (a 7-Scenes-layout recording with poses): the recording's twin is fused from "
    "other frames than those measured (or --twin is used), drawn at the measured poses, and the real "
    "depth, the default kinect_v1 model and a model fitted to the recording are compared on frames the "
    "fit did not see; the fitted parameters are written as a sensor profile (--out PROFILE.json) for "
    "`--sensor-profile`. Example: simloc calibrate --recording realdata/7scenes-redkitchen-700 "
    "--out kinect_v1_redkitchen.json --figure cal.png --table cal.md"
)
ORDER = 40


def add_arguments(p) -> None:
    p.add_argument("frames", nargs="*", metavar="PATH",
                   help="real depth frames: files, or folders holding TUM_depth.png / NYU_depth.pgm "
                        "(e.g. tests/data/tum-kinect-v1)")
    p.add_argument("--realdata", action="append", default=[], metavar="DIR",
                   help="a folder of real frames, e.g. one with tum-kinect-v1/ and nyu-kinect-v1/ "
                        "(repeatable; the same as giving it as PATH)")
    p.add_argument("--intrinsics", type=float, nargs=4, default=None, metavar=("FX", "FY", "CX", "CY"),
                   help="depth camera intrinsics in px for every frame (default: TUM's for .png, "
                        "NYU's raw depth camera for .pgm)")
    p.add_argument("--depth-scale", type=float, default=5000.0, metavar="S",
                   help="depth PNG units per metre (TUM RGB-D: 5000; millimetre PNGs: 1000)")
    p.add_argument("--figure", default=None, metavar="PNG",
                   help="where to write the figure (frames: default kinect_v1_calibration.png; "
                        "--recording: no figure unless given)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the numbers as JSON")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated frames")
    p.add_argument("--noise-scale", type=float, default=1.0, metavar="S",
                   help="noise_scale of the simulated frames")
    p.add_argument("--tolerance", type=float, default=0.15,
                   help="allowed relative error of the simulated quantisation step")
    g = p.add_argument_group("a real recording (--recording)")
    g.add_argument("--recording", default=None, metavar="DIR",
                   help="a 7-Scenes-layout recording (depth, poses, TrainSplit/TestSplit) to measure and fit")
    g.add_argument("--twin", default=None, metavar="TWIN.ply",
                   help="measure through this twin (simloc reconstruct output) instead of fusing one")
    g.add_argument("--split", choices=("test", "all"), default="test",
                   help="test: fuse the training split, measure the test split; all: fuse every other block of "
                        "50 frames and measure the blocks between, both ways (every frame measured through a "
                        "twin fused without it); with --twin: the frames measured")
    g.add_argument("--out", default=None, metavar="PROFILE.json",
                   help="the fitted sensor profile (required); with one twin (--split test or --twin) its hole "
                        "map goes beside it as PROFILE.holes.npz")
    g.add_argument("--table", default=None, metavar="TABLE.md", help="also write the comparison as Markdown")
    g.add_argument("--every", type=integer(1, 10_000), default=4, help="measure every N-th frame")
    g.add_argument("--no-control", action="store_true",
                   help="skip the synthetic control (the model against a twin of its own renders)")
    g.add_argument("--work", default=None, metavar="DIR",
                   help="keep the twins and renders in DIR (default: a temporary folder, removed)")
    g.add_argument("--workers", type=integer(1, 256), default=2, help="render processes")
    g.add_argument("--force", action="store_true", help="replace existing --out, --figure, --table, --work")
    g.add_argument("--no-progress", action="store_true", help="no progress bars")


def run_recording(args) -> int:
    from simloc.errors import SimlocError
    from simloc.format.lock import acquire
    from simloc.render.recording_calibration import RecordingCalibrationConfig, calibrate_recording

    if args.frames or args.realdata:
        raise SimlocError("--recording measures a recording; give frames (PATH, --realdata) or --recording, not both")
    if not args.out:
        raise SimlocError("--recording needs --out PROFILE.json (where the fitted sensor profile goes)")
    cfg = RecordingCalibrationConfig(
        recording=args.recording, out=args.out, twin=args.twin, split=args.split, figure=args.figure,
        table=args.table, every=args.every, seed=args.seed, control=not args.no_control, workers=args.workers,
        work=args.work, force=args.force, progress=not args.no_progress)
    out = Path(args.out)
    with acquire(out.parent, "simloc calibrate --out", name=f".simloc-{out.name}.lock"):
        rep = calibrate_recording(cfg)
    g = rep["goals"]["calibrated"]
    print("held-out frames: sd ratio calibrated/real per depth bin "
          + ", ".join("-" if x != x else f"{x:.2f}" for x in g["sd_ratio"])
          + f"; hole rate {g['hole_rate_diff_points']:+.1f} points; hole IoU {g['hole_iou']:.3f}")
    print(f"profile: {args.out}" + (f"; table: {args.table}" if args.table else "")
          + (f"; figure: {args.figure}" if args.figure else ""))
    return 0


def run(args) -> int:
    import numpy as np

    if args.recording is not None:
        return run_recording(args)
    recording_only = [f for f, v in (("--twin", args.twin), ("--out", args.out), ("--table", args.table))
                      if v is not None]
    if recording_only:
        from simloc.errors import SimlocError

        raise SimlocError(f"{recording_only[0]} needs --recording DIR")
    if args.figure is None:
        args.figure = "kinect_v1_calibration.png"

    from simloc.sensors.calibration import calibrate, figure, step_errors, table_markdown
    from simloc.sensors.kinect_v1 import KinectV1Params

    params = KinectV1Params(noise_scale=args.noise_scale, max_depth=10.0, off=("right_columns",))
    K = None
    if args.intrinsics is not None:
        fx, fy, cx, cy = args.intrinsics
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    comps = calibrate([*args.frames, *args.realdata], seed=args.seed, params=params, K=K,
                      depth_scale=args.depth_scale)
    print(table_markdown(comps))
    errs = step_errors(comps)
    worst = max(abs(e) for per in errs.values() for e in per.values())
    print(f"\nlargest quantisation-step error, simulated vs real: {100 * worst:.1f} % "
          f"(target {100 * args.tolerance:.0f} %)")
    Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
    figure(comps, args.figure)
    print(f"figure: {args.figure}")
    if args.json:
        data = {c.name: {"real": vars(c.real), "sim": vars(c.sim)} for c in comps}
        data["step_relative_error"] = errs
        Path(args.json).write_text(json.dumps(data, indent=2, default=str) + "\n")
    return 0 if worst <= args.tolerance else 1
