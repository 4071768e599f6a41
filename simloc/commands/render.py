"""simloc render: synthetic RGB-D sequences in the 7-Scenes layout."""

from __future__ import annotations

from simloc.commands._options import SEED, SIDE, WORKERS, check_sensor_params, integer, number
from simloc.commands._scene_args import add_mesh_arguments, mesh_options_from_args
from simloc.errors import SimlocError
from simloc.render.job import MAX_FRAMES, POSES, RIGS, RenderConfig, render_dataset
from simloc.render.sim7 import SIM7_NAME, render_sim7
from simloc.sensors import sensor_names
from simloc.sensors.profile import profile_params
from simloc.sensors.spec import parse_sensor_params

NAME = "render"
ORDER = 10
HELP = "render a synthetic RGB-D dataset in the 7-Scenes layout"
DESCRIPTION = (
    "Render sequences of a scene along handheld-like trajectories and write them in the 7-Scenes layout. "
    "--frames is the total over all sequences; --sequences K sequences are made, --test-sequences M of "
    "them are listed in TestSplit.txt (default: the scene's split, 6 sequences with 2 for testing for room)."
)


def _shard(text: str):
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise SimlocError(f"--shard expects I/N such as 2/4, got {text!r}") from None
    return i, n


def _check_has_effects(sensor: str, off: list) -> None:
    """--off needs a sensor model with switchable effects (kinect_v1); others are refused by name."""
    from simloc.sensors import get_sensor

    try:
        switchable = "off" in get_sensor(sensor).params()
    except SimlocError:  # an unknown name, or a model that needs parameters: reported later
        return
    if not switchable:
        raise SimlocError(f"--off {' '.join(off)}: the {sensor} sensor model has no effects to switch off "
                          f"(kinect_v1 has)")


def add_arguments(p):
    p.add_argument("--scene", default="room",
                   help="shipped scene name (see `simloc scenes`), sim7 (all seven sim-* scenes into --out/<scene>), "
                        "or a path to a .toml scene file or a mesh file (.obj .ply .glb .gltf .off .stl)")
    p.add_argument("--frames", type=integer(1, MAX_FRAMES), default=None,
                   help="total frames over all sequences (default: the scene's)")
    p.add_argument("--out", default=None, help="output folder (default: data/<scene>)")
    p.add_argument("--sensor", default="kinect_v1", help=f"sensor model: {', '.join(sensor_names())}")
    p.add_argument("--sensor-param", action="append", default=[], metavar="KEY=VALUE", type=str,
                   help="sensor model parameter (repeatable), e.g. --sensor-param max_depth=3.5")
    p.add_argument("--sensor-profile", default=None, metavar="PROFILE.json",
                   help="sensor parameters fitted to a real sensor (simloc calibrate --recording --out); "
                        "--sensor-param values override them")
    p.add_argument("--off", nargs="+", action="extend", default=[], metavar="EFFECT",
                   help="switch sensor effects off by name, depth or colour, e.g. --off motion_blur shadows "
                        "(kinect_v1's colour effects: motion_blur, exposure, white_balance, vignetting, "
                        "color_noise, jpeg)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of trajectories and sensor noise")
    p.add_argument("--sequences", type=integer(2, 1000), default=None,
                   help="number of sequences in all (default: the scene's)")
    p.add_argument("--test-sequences", type=integer(1, 999), default=None, help="how many of them go to TestSplit.txt")
    p.add_argument("--width", type=SIDE, default=640, help="image width, px")
    p.add_argument("--height", type=SIDE, default=480, help="image height, px")
    p.add_argument("--focal", type=number(0, 1e6, lo_open=True), default=None,
                   help="depth camera focal length, px (default 585 at 640 px width, scaled with --width)")
    p.add_argument("--rig", choices=RIGS, default=None,
                   help="registered: one camera for colour and depth; "
                        "7scenes: colour from an f=525 camera 2.5 cm beside the depth camera; "
                        "source: a digital twin's recording's own rig (its camera.json, else the 7-Scenes rig). "
                        "Default: source for a twin (--scene TWIN.ply), registered otherwise")
    p.add_argument("--workers", type=WORKERS, default=0, help="render processes (0 = one per core)")
    p.add_argument("--shard", type=str, default="1/1", help="render only share I of N of the sequences")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--force", action="store_true", help="replace an existing dataset in --out")
    p.add_argument("--gl", choices=["osmesa", "egl"], default=None,
                   help="headless GL platform (default: $PYOPENGL_PLATFORM, else osmesa)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--trajectory", action="append", default=None, metavar="PATH",
                   help="render along given poses instead of planning (repeatable, one sequence each): a 7-Scenes "
                        "sequence folder of frame-XXXXXX.pose.txt files, a 7-Scenes scene folder (all its seq-XX), "
                        "a TUM file 'timestamp tx ty tz qx qy qz qw', or a COLMAP images.txt; --frames is then not "
                        "needed")
    p.add_argument("--trajectory-align", action="store_true",
                   help="move the given poses (all with one rigid transform) upright into the scene's camera volume: "
                        "the cameras' up -> z, centred in the volume; the written poses are then the moved ones")
    p.add_argument("--jitter", default=None, metavar="METRESm,DEGREESdeg",
                   help="with --trajectory: move every given pose by a seeded random rigid perturbation within these "
                        "bounds (camera centre within METRES, view direction turned by at most DEGREES), on a path "
                        "through free space, e.g. 0.2m,15deg; default: replay the poses exactly")
    p.add_argument("--copies", type=integer(1, 1000), default=1,
                   help="with --trajectory: replay every given sequence K times (copy c of sequence s is written as "
                        "sequence c*N+s, N the largest given sequence number)")
    p.add_argument("--max-unobserved", type=number(0, 1), default=None,
                   help="with --jitter or --poses free-space and a digital twin (--scene TWIN.ply): re-draw a pose "
                        "whose share of pixels "
                        "where the twin has no surface exceeds this (default 0.2; refused for other scenes)")
    p.add_argument("--foreign-trajectory", action="store_true",
                   help="let a digital twin replay --trajectory poses of a dataset that names another world frame "
                        "(they are taken as poses in the twin's frame; a warning and the manifest say so)")
    p.add_argument("--poses", choices=POSES, default=None,
                   help="free-space: --frames N new views over a digital twin's free space (LENS-style): centres "
                        "spread evenly inside the recording's camera volume, at least --clearance from every "
                        "surface, each looking at surface the recording observed; stills (no motion blur), all "
                        "for training; the recording's test poses are never read")
    add_mesh_arguments(p)


def run(args) -> int:
    if args.resume and args.force:
        raise SimlocError("--resume and --force exclude each other")
    if args.trajectory_align and not args.trajectory:
        raise SimlocError("--trajectory-align needs --trajectory")
    given_params = parse_sensor_params(args.sensor_param)
    params = profile_params(args.sensor_profile, args.sensor, given_params)
    if args.off:  # added to any off=[...] given with --sensor-param or the profile
        _check_has_effects(args.sensor, args.off)
        given = params.get("off") or []
        params["off"] = list(dict.fromkeys([*(given.split(",") if isinstance(given, str) else given), *args.off]))
    only_off = args.off and not given_params and not args.sensor_profile
    check_sensor_params(args.sensor, params, flag="--off" if only_off else "--sensor-param")
    cfg = RenderConfig(
        scene=args.scene, frames=args.frames, out=args.out, sensor=args.sensor,
        sensor_params=params, seed=args.seed, sequences=args.sequences,
        test_sequences=args.test_sequences, width=args.width, height=args.height, focal=args.focal,
        workers=args.workers, shard=_shard(args.shard), resume=args.resume, force=args.force, gl=args.gl,
        rig=args.rig, progress=not args.no_progress, trajectory=args.trajectory,
        trajectory_align=args.trajectory_align, jitter=args.jitter, copies=args.copies,
        max_unobserved=args.max_unobserved, foreign_trajectory=args.foreign_trajectory, poses=args.poses,
    )
    if args.scene == SIM7_NAME:
        for s in render_sim7(cfg):
            print(f"wrote {s['out']}: {s['rendered']} frames rendered"
                  + (f", {s['skipped']} already there" if s["skipped"] else "")
                  + (f" in {s['seconds']:.1f} s ({s['fps']:.1f} frames/s)" if s["rendered"] else ""))
        return 0
    cfg.mesh_options = mesh_options_from_args(args)
    s = render_dataset(cfg)
    print(f"wrote {s['out']}: {s['rendered']} frames rendered"
          + (f", {s['skipped']} already there" if s["skipped"] else "")
          + (f" in {s['seconds']:.1f} s ({s['fps']:.1f} frames/s, {s['workers']} workers)" if s["rendered"] else ""))
    return 0
