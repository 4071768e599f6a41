"""`simloc degrade`: apply a sensor model to a rendered dataset's ideal depth."""

from __future__ import annotations

import time
from pathlib import Path

from simloc.commands._options import check_sensor_params, integer, number

NAME = "degrade"
HELP = "apply a sensor model to a dataset's ideal depth and write a new dataset (no re-rendering)"
DESCRIPTION = (
    "Read each frame's depth.ideal.png (and material.png), write a new depth.png made by the "
    "sensor model, and link (or copy) colour, poses, ideal depth and materials into a complete "
    "dataset whose manifest records the sensor and a 'degraded_from' entry. Deterministic per "
    "frame; rerun the same command to resume. Depth effects of kinect_v1: lateral, shadows, "
    "window, noise, quantisation, edges, grazing, range, materials, right_columns."
)
ORDER = 30


def add_arguments(p) -> None:
    p.add_argument("--in", dest="src", required=True, metavar="DIR", help="rendered dataset")
    p.add_argument("--out", dest="dst", required=True, metavar="DIR2", help="new dataset folder")
    p.add_argument("--sensor", default="kinect_v1", help="sensor model name (see the registry)")
    p.add_argument("--noise-scale", type=number(0, 100), default=None, metavar="S",
                   help="scale of the stochastic parts (0 = none, 1 = Kinect v1, >1 worse); "
                        "default: the model's own (1)")
    p.add_argument("--off", nargs="+", action="extend", default=[], metavar="EFFECT",
                   help="switch effects off by name, e.g. --off shadows grazing")
    p.add_argument("--near-mode", action="store_true", help="Kinect near mode (0.4-3.0 m)")
    p.add_argument("--sensor-param", action="append", default=[], metavar="KEY=VALUE",
                   help="any other sensor parameter (repeatable, JSON values), e.g. "
                        "--sensor-param edge_jump_px=2 --sensor-param max_depth=3.5")
    p.add_argument("--sensor-profile", default=None, metavar="PROFILE.json",
                   help="sensor parameters fitted to a real sensor (simloc calibrate --recording --out); "
                        "the options above override them")
    p.add_argument("--workers", type=integer(1, 256), default=2, help="worker processes")


def run(args) -> int:
    from simloc.dataset.degrade import degrade_dataset
    from simloc.sensors.profile import profile_params
    from simloc.sensors.spec import parse_sensor_params

    params = parse_sensor_params(args.sensor_param)
    check_sensor_params(args.sensor, params)
    if args.noise_scale is not None:
        params["noise_scale"] = args.noise_scale
    if args.off:
        params["off"] = list(dict.fromkeys(args.off))
    if args.near_mode:
        params["near_mode"] = True
    params = profile_params(args.sensor_profile, args.sensor, params)
    t0 = time.perf_counter()
    m = degrade_dataset(Path(args.src), Path(args.dst), args.sensor, params, workers=args.workers)
    n = sum(int(v) for v in m["frames_per_sequence"].values())
    dt = time.perf_counter() - t0
    print(f"degraded {n} frames with {m['sensor']['name']} into {args.dst} in {dt:.1f} s")
    return 0
