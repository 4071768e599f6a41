"""`simloc calibrate`: compare the kinect_v1 model with real Kinect v1 frames (TUM, NYU)."""

from __future__ import annotations

import json
from pathlib import Path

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
    "simloc calibrate tests/data/tum-kinect-v1 --figure cal.png"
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
    p.add_argument("--figure", default="kinect_v1_calibration.png", metavar="PNG",
                   help="where to write the figure")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the numbers as JSON")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated frames")
    p.add_argument("--noise-scale", type=float, default=1.0, metavar="S",
                   help="noise_scale of the simulated frames")
    p.add_argument("--tolerance", type=float, default=0.15,
                   help="allowed relative error of the simulated quantisation step")


def run(args) -> int:
    import numpy as np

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
