"""`simloc calibrate`: compare the kinect_v1 model with real Kinect v1 frames (TUM, NYU)."""

from __future__ import annotations

import json
from pathlib import Path

NAME = "calibrate"
HELP = "measure real Kinect v1 frames and the kinect_v1 model side by side; write a figure"
DESCRIPTION = (
    "For each real Kinect v1 frame in --realdata (TUM RGB-D, NYU Depth v2 raw), rebuild the "
    "view's geometry from the frame, simulate kinect_v1 on it and print, side by side: the "
    "quantisation step at 1.5, 2.0, 2.6 and 3.2 m, the invalid-pixel fraction, holes near depth "
    "edges and the noise on planar patches. Writes a PNG of real and simulated depth crops and "
    "histograms. Exits 1 when a quantisation step is more than 15 %% off the real one."
)
ORDER = 40


def add_arguments(p) -> None:
    from simloc.sensors.calibration import DEFAULT_REALDATA

    p.add_argument("--realdata", default=str(DEFAULT_REALDATA), metavar="DIR",
                   help="folder with tum-kinect-v1/ and nyu-kinect-v1/")
    p.add_argument("--figure", default="kinect_v1_calibration.png", metavar="PNG",
                   help="where to write the figure")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the numbers as JSON")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated frames")
    p.add_argument("--noise-scale", type=float, default=1.0, metavar="S",
                   help="noise_scale of the simulated frames")
    p.add_argument("--tolerance", type=float, default=0.15,
                   help="allowed relative error of the simulated quantisation step")


def run(args) -> int:
    from simloc.sensors.calibration import calibrate, figure, step_errors, table_markdown
    from simloc.sensors.kinect_v1 import KinectV1Params

    params = KinectV1Params(noise_scale=args.noise_scale, max_depth=10.0, off=("right_columns",))
    comps = calibrate(args.realdata, seed=args.seed, params=params)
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
