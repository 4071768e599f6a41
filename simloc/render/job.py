"""`simloc render`: plan sequences, render them in worker processes, write the dataset.

Every frame depends only on (seed, sequence, frame index), so the output is the same bytes
whatever the number of workers, the shard or an interruption; `--resume` skips frames whose
files all exist. Render workers never import torch.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import simloc
from simloc.dataset.runner import (
    clear_listed,
    env_defaults,
    folder_entries,
    open_output,
    plan_chunks,
    run_chunks,
)
from simloc.dataset.writer import frame_complete, write_frame
from simloc.errors import SimlocError
from simloc.format import (
    CameraRig,
    DatasetFormatError,
    PinholeIntrinsics,
    atomic_write_bytes,
    sequence_numbers,
    seven_scenes_T_color_depth,
    write_camera_json,
    write_split,
)
from simloc.format.lock import acquire
from simloc.format.manifest import read_manifest, world_frame_of
from simloc.format.progress import progress as show_progress
from simloc.geometry import invert_rigid
from simloc.render import free_views, twin
from simloc.render.trajectory import MotionConfig, SequencePlan, plan_sequence
from simloc.render.trajectory_io import load_replay, replay_plans
from simloc.scene.build import build_scene
from simloc.scene.library import resolve_scene
from simloc.sensors import get_sensor
from simloc.sensors.base import FrameContext, frame_rng
from simloc.sensors.scale import sensor_record, sensor_scale

CHUNK = 20  # frames per work unit
MAX_FRAMES = 10_000_000  # per run; far beyond any dataset of this kind (7-Scenes has 43,000 frames)
MIN_BYTES_PER_PIXEL = 0.5  # lower bound of a frame's PNG files per pixel, for the free-space check
RIGS = ("registered", "7scenes", "source")  # source: a twin's recording's own rig (TWIN.json "camera")
DEFAULT_MAX_UNOBSERVED = 0.2
POSES = ("free-space",)
FREE_SPACE_FIGURE = "free-space.png"  # written beside a --poses free-space render


@dataclass
class RenderConfig:
    scene: str = "room"
    frames: int | None = None  # total over all sequences; None = the scene's default
    out: str | None = None  # default data/<scene>
    sensor: str = "kinect_v1"
    sensor_params: dict = field(default_factory=dict)
    seed: int = 0
    sequences: int | None = None
    test_sequences: int | None = None
    width: int = 640
    height: int = 480
    focal: float | None = None  # depth camera focal length, px; default 585 scaled to the width
    workers: int = 0  # 0 = one per core
    shard: tuple = (1, 1)
    resume: bool = False
    force: bool = False
    gl: str | None = None
    fps: float = 30.0
    rig: str | None = None  # None: "source" for a digital twin, "registered" otherwise
    progress: bool = True
    trajectory: list | None = None  # replay given poses (7-Scenes sequence folders / TUM files)
    trajectory_align: bool = False  # move the given poses into the scene's camera volume, z up
    mesh_options: dict = field(default_factory=dict)  # scene_from_mesh_file options for mesh scenes
    jitter: str | None = None  # "0.2m,15deg": perturb every replayed pose (simloc.render.twin)
    copies: int = 1  # replay every given sequence this many times
    max_unobserved: float | None = None  # with jitter and a twin: re-draw views that see no surface in more of
    # the image than this (None: DEFAULT_MAX_UNOBSERVED; refused for a scene that is not a twin)
    foreign_trajectory: bool = False  # a twin replays poses of a dataset of another world frame (said, recorded)
    poses: str | None = None  # "free-space": new views over a twin's free space (simloc.render.free_views)


def test_sequence_ids(n: int, m: int) -> list[int]:
    """m of n sequences, spread evenly and never the first (chess-like: 6, 2 -> [3, 6])."""
    return sorted({min(n, int((i + 0.5) * n / m + 0.5) + 1) for i in range(m)})


def plan_sequences(frames: int, n: int, m: int, test_ids: list[int] | None = None) -> list[SequencePlan]:
    if n < 2:
        raise SimlocError(f"--sequences must be at least 2 (one train, one test), got {n}")
    if not 0 < m < n:
        raise SimlocError(f"--test-sequences must be between 1 and {n - 1} for {n} sequences, got {m}")
    if frames <= 0:
        raise SimlocError(f"--frames must be positive, got {frames}")
    if frames < n:
        raise SimlocError(f"--frames {frames} is fewer than the {n} sequences (each needs at least one frame)")
    test = set(test_ids) if test_ids and len(test_ids) == m and max(test_ids) <= n else set(test_sequence_ids(n, m))
    base, extra = divmod(frames, n)
    return [SequencePlan(k, base + (1 if k <= extra else 0), "test" if k in test else "train")
            for k in range(1, n + 1)]


def default_rig(spec) -> str:
    """The rig a scene renders in without --rig: a twin in its recording's own rig, else registered."""
    return "source" if spec is not None and spec.twin else "registered"


def source_rig(spec, width: int, height: int) -> CameraRig:
    """A twin's recording rig (TWIN.json "camera": the source's camera.json, or the 7-Scenes rig when
    the source had none), its intrinsics scaled to width x height."""
    if spec is None or not spec.twin:
        raise SimlocError("--rig source needs a digital twin as --scene (a mesh written by simloc reconstruct, "
                          "with TWIN.json beside it)")
    cam = spec.twin.get("camera")
    try:
        rig = CameraRig.from_json(cam, source=f"{spec.source}: TWIN.json camera") if cam is not None \
            else CameraRig.seven_scenes_default()
    except DatasetFormatError as e:
        raise SimlocError(str(e)) from None
    sx, sy = width / rig.width, height / rig.height
    rig.depth, rig.color = rig.depth.scaled(sx, sy), rig.color.scaled(sx, sy)
    rig.width, rig.height = width, height
    return rig


def camera_rig(cfg: RenderConfig, spec=None) -> CameraRig:
    """The rig of a render: cfg.rig (None: default_rig(spec)) at cfg.width x cfg.height."""
    s = cfg.width / 640.0
    if cfg.focal is not None and not (np.isfinite(cfg.focal) and cfg.focal > 0):
        raise SimlocError(f"--focal must be a positive number of pixels, got {cfg.focal}")
    name = cfg.rig or default_rig(spec)
    if name == "source":
        if cfg.focal is not None:
            raise SimlocError(f"--focal {cfg.focal:g}: a twin renders in its recording's own rig by default "
                              f"(TWIN.json camera); give --rig registered or --rig 7scenes to set a focal length")
        return source_rig(spec, cfg.width, cfg.height)
    f = cfg.focal if cfg.focal is not None else 585.0 * s
    depth = PinholeIntrinsics(f, f, cfg.width / 2.0, cfg.height / 2.0)
    if name == "registered":
        return CameraRig(width=cfg.width, height=cfg.height, depth=depth, color=depth, registered=True)
    if name == "7scenes":
        T = seven_scenes_T_color_depth()  # colour <- depth of the real 7-Scenes Kinect, rotation included
        color = PinholeIntrinsics(525.0 * s, 525.0 * s, cfg.width / 2.0, cfg.height / 2.0)
        return CameraRig(width=cfg.width, height=cfg.height, depth=depth, color=color,
                         T_color_depth=T.tolist(), registered=False)
    raise SimlocError(f"unknown --rig {cfg.rig!r}; choose one of {', '.join(RIGS)}")


# ---------------------------------------------------------------- worker side

_W: dict = {}


def _worker_init(geometry, width, height, gl, sensor_name, sensor_params, seed, rig_json, out, fps, views=None):
    from simloc.render.renderer import Renderer  # imports pyrender/OpenGL in this process only

    rig = CameraRig.from_json(rig_json)
    sensor = get_sensor(sensor_name, **sensor_params)
    scale = sensor_scale(sensor, width, height)  # renders at the sensor's native grid
    _W.update(
        renderer=Renderer(geometry, scale.native_width, scale.native_height, gl=gl),
        sensor=sensor, scale=scale,
        seed=seed, rig=rig, out=Path(out), fps=fps,
        K_depth=scale.native_K(rig.depth.matrix()), K_color=scale.native_K(rig.color.matrix()),
        T_depth_color=invert_rigid(np.asarray(rig.T_color_depth)),
        views=views or {},  # twin / jitter options (_view_options)
    )


def _close_worker() -> None:
    _W["renderer"].close()
    _W.clear()


def _render_view(T_world_cam: np.ndarray, K: np.ndarray):
    """Render another view in this worker: (rgb, ideal depth)."""
    rgb, depth, _ = _W["renderer"].render(T_world_cam, K)
    return rgb, depth


def _render_chunk(task) -> int:
    seq, start, poses, prev = task
    w = _W
    r, sensor, rig = w["renderer"], w["sensor"], w["rig"]
    done = unmoved = 0
    views = w["views"]
    for i, T in enumerate(poses):
        index = start + i
        T_prev = T if views.get("stills") else prev if i == 0 else poses[i - 1]
        if views.get("jitter") is not None:
            T, T_prev, rgb, depth_ideal, flags, draws = twin.draw_view(
                lambda T_: r.render(T_, w["K_depth"]), T, T_prev, views["jitter"], views["free"],
                views["max_unobserved"] if views["twin"] else None, frame_rng(w["seed"], seq, index, 2))
            unmoved += draws == 0
        else:
            rgb, depth_ideal, flags = r.render(T, w["K_depth"])
        if views.get("twin"):
            flags = twin.mark_unobserved(flags, depth_ideal)
        if not rig.registered:
            rgb, _, _ = r.render(T @ w["T_depth_color"], w["K_color"])
        ctx = FrameContext(K_depth=w["K_depth"], material_flags=flags, T_world_cam=T,
                           T_world_cam_prev=T_prev, fps=w["fps"], seed=w["seed"], sequence=seq,
                           frame_index=index, rgb=rgb if rig.registered else None, render_view=_render_view)
        depth = sensor.depth(depth_ideal, ctx, frame_rng(w["seed"], seq, index, 0))
        rgb = sensor.color(rgb, ctx, frame_rng(w["seed"], seq, index, 1))
        sc = w["scale"]
        rgb, depth, depth_ideal = sc.color_to_output(rgb), sc.depth_to_output(depth), sc.pick(depth_ideal)
        flags = None if flags is None else sc.pick(flags)
        write_frame(w["out"], seq, index, rgb, depth, depth_ideal, flags, T)
        done += 1
    return done, unmoved


# ---------------------------------------------------------------- parent side

def _max_unobserved(cfg: RenderConfig) -> float:
    return DEFAULT_MAX_UNOBSERVED if cfg.max_unobserved is None else cfg.max_unobserved


def _view_setup(cfg: RenderConfig, spec, replay):
    """Checks --jitter/--copies/--max-unobserved and a twin's trajectory world frame; returns (replay
    with copies, their identity entries)."""
    if cfg.max_unobserved is not None and not spec.twin:
        raise SimlocError(f"--max-unobserved: only for a digital twin (a mesh of simloc reconstruct with its "
                          f"TWIN.json beside it); {spec.source} is not one")
    if replay is None:
        if cfg.jitter or cfg.copies != 1:
            raise SimlocError("--jitter and --copies need --trajectory (they perturb and repeat given poses)")
        if cfg.foreign_trajectory:
            raise SimlocError("--foreign-trajectory needs --trajectory and a digital twin --scene")
        return None, {}
    if cfg.jitter:
        jitter = twin.parse_jitter(cfg.jitter)
        twin.check_jitter_in_scene(jitter, spec, cfg.jitter)
    if spec.twin:
        _check_trajectory_frame(cfg, spec)
    elif cfg.foreign_trajectory:
        raise SimlocError(f"--foreign-trajectory: only for a digital twin --scene; {spec.source} is not one")
    if spec.twin and cfg.trajectory_align:
        raise SimlocError(f"--trajectory-align: {spec.source} is a digital twin, whose poses are its source's "
                          f"({spec.twin.get('world_frame')}); aligning would move them out of that frame")
    if not 0.0 <= _max_unobserved(cfg) <= 1.0:
        raise SimlocError(f"--max-unobserved {cfg.max_unobserved}: expected a share between 0 and 1")
    ident = {}
    if cfg.copies != 1 or cfg.jitter:
        # new views are training material: only a scene folder's own TestSplit.txt keeps copies of its test
        # sequences out of training (a lone trajectory would otherwise count as a test sequence)
        from_split_file = len(cfg.trajectory) == 1 and (Path(cfg.trajectory[0]) / "TestSplit.txt").is_file()
        replay, sources = twin.expand_copies(replay, cfg.copies, keep_test=from_split_file or not cfg.jitter)
        ident = {"jitter": twin.parse_jitter(cfg.jitter).to_json() if cfg.jitter else None, "copies": cfg.copies,
                 "max_unobserved": _max_unobserved(cfg) if (cfg.jitter and spec.twin) else None,
                 "sequence_sources": {str(k): {"sequence": s, "copy": c} for k, (s, c) in sources.items()}}
    return replay, ident


def trajectory_world_frame(path: str | Path) -> str | None:
    """The world frame of a --trajectory's poses: its dataset's (a scene folder, or the scene folder
    of a sequence folder), or None when the poses name no dataset (a TUM file, a lone folder)."""
    p = Path(path)
    if p.is_dir() and sequence_numbers(p):
        return world_frame_of(p)
    q = p.parent
    if p.is_dir() and any((q / n).is_file() for n in ("manifest.json", "TrainSplit.txt", "TestSplit.txt")):
        return world_frame_of(q)
    return None


def _check_trajectory_frame(cfg: RenderConfig, spec) -> None:
    """A twin replays poses of its own world frame only, unless --foreign-trajectory (then said)."""
    want = spec.twin.get("world_frame")
    for t in cfg.trajectory:
        got = trajectory_world_frame(t)
        if got is None or got == want:
            continue
        if not cfg.foreign_trajectory:
            raise SimlocError(f"--trajectory {t}: its poses are in world frame {got!r}, but the twin {spec.source} "
                              f"is in {want!r}; a twin replays poses of its own world frame (or pass "
                              f"--foreign-trajectory to take them as poses in the twin's frame)")
        print(f"simloc render: warning: --foreign-trajectory: the poses of {t} (world frame {got!r}) are taken "
              f"as poses in the twin's world frame {want!r}; the manifest records it", file=sys.stderr)


def _view_options(cfg: RenderConfig, spec, built) -> dict:
    """What render workers need to draw twin views and jittered poses."""
    jitter = twin.parse_jitter(cfg.jitter) if cfg.jitter else None
    return {"twin": spec.twin is not None, "jitter": jitter, "free": built.free if jitter else None,
            "max_unobserved": _max_unobserved(cfg), "stills": cfg.poses == "free-space"}


def _free_space_setup(cfg: RenderConfig, spec) -> tuple[list[SequencePlan], dict]:
    """Checks a --poses free-space request; returns its plans (all training sequences) and identity entries."""
    if cfg.poses not in POSES:
        raise SimlocError(f"--poses {cfg.poses!r}: expected one of {', '.join(POSES)}")
    if not spec.twin:
        raise SimlocError(f"--poses free-space: --scene {cfg.scene} is not a digital twin (a mesh written by "
                          f"simloc reconstruct, with TWIN.json beside it)")
    given = [f for f, v in (("--trajectory", cfg.trajectory), ("--jitter", cfg.jitter),
                            ("--copies", cfg.copies != 1), ("--sequences", cfg.sequences is not None),
                            ("--test-sequences", cfg.test_sequences is not None)) if v]
    if given:
        raise SimlocError(f"--poses free-space cannot be combined with {', '.join(given)}: it plans --frames N "
                          f"views in sequences of at most {free_views.SEQUENCE_FRAMES}, all for training")
    if cfg.frames is None:
        raise SimlocError("--poses free-space needs --frames N (how many views)")
    if not 0.0 <= _max_unobserved(cfg) <= 1.0:
        raise SimlocError(f"--max-unobserved {cfg.max_unobserved}: expected a share between 0 and 1")
    free_views.recording_poses(spec.twin)  # the source's training poses are readable, before anything else
    sizes = free_views.sequence_sizes(cfg.frames)
    plans = [SequencePlan(k, n, "train") for k, n in enumerate(sizes, 1)]
    ident = {"poses": "free-space", "clearance": spec.camera.clearance, "max_unobserved": _max_unobserved(cfg),
             "motion_blur": "off (stills: each view's previous pose is itself)"}
    return plans, ident


def _plan_free_space(geometry, req, gl):
    """In a render process: (views (N, 4, 4), counts)."""
    from simloc.render.renderer import Renderer

    w, h = req.check_size
    r = Renderer(geometry, w, h, gl=gl)
    try:
        return free_views.plan_free_space(req, lambda T, K: r.render(T, K, depth_only=True)[1])
    finally:
        r.close()


def build_surface_sample(built, seed: int, n: int = 20000) -> np.ndarray:
    """(n, 3) seeded points on the scene's surface."""
    import trimesh

    return np.asarray(trimesh.sample.sample_surface(built.collision, n, seed=int(seed % 2**32))[0])


WORKER_ENV = {"LP_NUM_THREADS": "1"}  # one llvmpipe thread per render process


def render_workers(cfg: RenderConfig) -> int:
    """The render processes asked for (--workers, default one per core); one renders in this process."""
    return cfg.workers or os.cpu_count() or 1


def free_space_poses(cfg: RenderConfig, spec, built, rig: CameraRig) -> tuple[dict, dict]:
    """{sequence: (N, 4, 4)} views over the twin's free space and the planner's counts. The planner
    renders where the frames will: in this process with one worker (run_chunks renders there), else
    in one spawned render process, so that a process whose workers render never opens GL itself."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    recorded = np.concatenate(list(free_views.recording_poses(spec.twin).values()))
    s = free_views.CHECK_WIDTH / rig.width
    size = (free_views.CHECK_WIDTH, max(1, int(round(rig.height * s))))
    K = rig.depth.scaled(s, size[1] / rig.height).matrix()
    surface = build_surface_sample(built, cfg.seed)
    req = free_views.FreeSpaceRequest(
        frames=cfg.frames, clearance=spec.camera.clearance, max_unobserved=_max_unobserved(cfg), seed=cfg.seed,
        recorded=recorded, K_check=K, check_size=size, surface=surface,
        free_origin=built.free.origin, free_pitch=built.free.pitch, free_clearance=built.free.clearance,
        progress=cfg.progress)
    if render_workers(cfg) == 1:
        T, counts = _plan_free_space(built.geometry, req, cfg.gl)
    else:
        with env_defaults(WORKER_ENV), ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
            T, counts = pool.submit(_plan_free_space, built.geometry, req, cfg.gl).result()
    seqs = free_views.split_sequences(T)
    return {k: t for k, t in enumerate(seqs, 1)}, counts


def _scene_digest(spec) -> str:
    try:
        return hashlib.sha256(Path(spec.source).read_bytes()).hexdigest()[:16]
    except OSError:
        return ""


def _identity(cfg: RenderConfig, spec, plans, rig, sensor) -> dict:
    """The part of the manifest that must match for --resume to continue a run."""
    return {
        "scene": spec.name,
        "scene_digest": _scene_digest(spec),
        "sensor": sensor_record(sensor, sensor_scale(sensor, cfg.width, cfg.height)),
        "seed": cfg.seed,
        "width": cfg.width,
        "height": cfg.height,
        "fps": cfg.fps,
        "rig": cfg.rig or default_rig(spec),
        "camera": rig.to_json(),
        "sequences": [p.seq for p in plans],
        "train_sequences": [p.seq for p in plans if p.split == "train"],
        "test_sequences": [p.seq for p in plans if p.split == "test"],
        "frames_per_sequence": {str(p.seq): p.frames for p in plans},
    }


def _output_check(cfg: RenderConfig, identity: dict):
    """Accept, clear (--force) or refuse what the output folder holds (see open_output)."""
    shards = cfg.shard[1] > 1

    def check(out: Path, old: dict | None, empty: bool) -> None:
        if empty:
            return
        sibling = shards and old is not None and not _identity_diff(old, identity)
        if shards and old is not None and not sibling and not cfg.force:
            raise SimlocError(f"--shard: {out} holds a dataset rendered with different settings "
                              f"({', '.join(_identity_diff(old, identity))}); shards join only a folder of "
                              f"their own job (same options), or use --force to replace it")
        if cfg.force and not sibling:
            clear_listed(out, "simloc render --force")
            return
        if cfg.resume or sibling:
            if old is None:
                raise SimlocError(f"--resume: {out} has no manifest.json, so it was not made by simloc render")
            diff = _identity_diff(old, identity)
            if diff:
                raise SimlocError(
                    f"--resume: {out} was rendered with different settings ({', '.join(diff)}); "
                    f"use the same options, or --force to replace it"
                )
            for tmp in out.glob("seq-*/.*.tmp"):  # leftovers of writes a kill interrupted
                tmp.unlink()
            return
        raise SimlocError(f"output folder {out} exists and is not empty; use --resume to continue it "
                          f"or --force to replace it")
    return check


def _manifest_lock(out: Path, shards: int):
    """Shards of one job update one manifest in turn; a lone job needs no more than its folder lock."""
    if shards == 1:
        return contextlib.nullcontext()
    return acquire(out, "simloc render", name=".simloc.manifest.lock", wait=True)


def _identity_diff(old: dict, identity: dict) -> list[str]:
    return [k for k in identity if old.get(k) != identity[k]]


def _precheck_output(out: Path, cfg: RenderConfig) -> None:
    """What can be told of the output folder without the scene: a file, or a folder in use."""
    if out.exists() and not out.is_dir():
        raise SimlocError(f"--out {out}: exists and is not a folder")
    if cfg.resume or cfg.force or cfg.shard[1] > 1 or not folder_entries(out):
        return
    raise SimlocError(f"output folder {out} exists and is not empty; use --resume to continue it "
                      f"or --force to replace it")


def check_request(cfg: RenderConfig, plans: list[SequencePlan], out: Path) -> None:
    """Refuse, before anything expensive, a request that cannot be written: an output path that is
    a file, or more frames than the free disk space holds (at a lower bound of the compressed size)."""
    if out.exists() and not out.is_dir():
        raise SimlocError(f"--out {out}: exists and is not a folder")
    base = out
    while not base.exists():
        if base.parent == base:
            break
        base = base.parent
    if not base.is_dir():
        raise SimlocError(f"--out {out}: not writable ({base} is a file, not a folder)")
    if not os.access(base, os.W_OK | os.X_OK):
        raise SimlocError(f"output folder {out} is not writable ({base} is read-only for this user)")
    frames = sum(p.frames for p in plans)
    if frames > MAX_FRAMES:
        raise SimlocError(f"--frames {frames}: at most {MAX_FRAMES} frames per run")
    need = frames * cfg.width * cfg.height * MIN_BYTES_PER_PIXEL
    free = shutil.disk_usage(base).free
    if need > free and not cfg.resume:  # a resumed run has most of its frames on disk already
        raise SimlocError(f"--frames {frames} at {cfg.width}x{cfg.height} needs at least {need / 2**30:.1f} GiB "
                          f"and {base} has {free / 2**30:.1f} GiB free; render fewer or smaller frames")


def render_dataset(cfg: RenderConfig) -> dict:
    """Render a dataset; returns a summary dict (frames rendered, skipped, seconds, fps)."""

    if not (16 <= cfg.width <= 8192 and 16 <= cfg.height <= 8192):
        raise SimlocError(f"--width and --height must be in 16..8192 px, got {cfg.width}x{cfg.height}")
    if not 0 <= cfg.seed < 2**63:
        raise SimlocError(f"--seed must be a non-negative integer, got {cfg.seed}")
    i, n = cfg.shard
    if not 1 <= i <= n:
        raise SimlocError(f"--shard must be I/N with 1 <= I <= N, got {i}/{n}")
    sensor = get_sensor(cfg.sensor, **cfg.sensor_params)
    if cfg.out is not None:  # the output before the scene (a mesh's tour takes seconds to plan)
        _precheck_output(Path(cfg.out), cfg)
    spec = resolve_scene(cfg.scene, **cfg.mesh_options)
    replay = None
    free_identity = {}
    if cfg.poses is not None:
        plans, free_identity = _free_space_setup(cfg, spec)
        n_seq = len(plans)
    elif cfg.trajectory:

        replay = load_replay(cfg.trajectory)
        replay, view_identity = _view_setup(cfg, spec, replay)
        plans = replay_plans(replay, cfg, spec)
        n_seq = len(plans)
    else:
        _view_setup(cfg, spec, None)
        n_seq = spec.sequences if cfg.sequences is None else cfg.sequences
        m_seq = cfg.test_sequences if cfg.test_sequences is not None else min(spec.test_sequences, n_seq - 1)
        frames = cfg.frames if cfg.frames is not None else spec.frames_per_sequence * n_seq
        default_split = cfg.sequences is None and cfg.test_sequences is None
        plans = plan_sequences(frames, n_seq, m_seq, getattr(spec, "test_ids", None) if default_split else None)
    rig = camera_rig(cfg, spec)
    out = Path(cfg.out or Path("data") / spec.name)
    identity = json.loads(json.dumps(_identity(cfg, spec, plans, rig, sensor)))  # as stored: tuples -> lists
    if replay is not None:
        identity["trajectory_digest"] = hashlib.sha256(
            b"".join(replay.sequences[p.seq].T_world_cam.tobytes() for p in plans)).hexdigest()[:16]
        if replay.alignment is not None:
            identity["trajectory_alignment"] = np.round(replay.alignment, 12).tolist()
    if replay is not None:
        identity.update(view_identity)
    identity.update(free_identity)
    if cfg.mesh_options:
        identity["mesh_options"] = json.loads(json.dumps(dict(sorted(cfg.mesh_options.items()))))
    check_request(cfg, plans, out)
    mine = [p for p in plans if (p.seq - 1) % n == i - 1]
    with open_output(out, "simloc render", _output_check(cfg, identity), shared=n > 1) as job:
        return _render_into(job, cfg, spec, plans, mine, identity, rig, replay, n_seq)


JITTER_PROBES = 20  # recorded poses tried before rendering, to refuse a --jitter that moves none


def _check_jitter_feasible(cfg: RenderConfig, built, poses: dict, mine) -> None:
    """Refuse, before any frame is written, a --jitter under which no probed pose keeps a free path."""
    allT = [T for p in mine for T in poses[p.seq]]
    if not allT:
        return
    jitter = twin.parse_jitter(cfg.jitter)
    pick = np.unique(np.linspace(0, len(allT) - 1, min(JITTER_PROBES, len(allT))).round().astype(int))
    rng = np.random.default_rng([cfg.seed, 0x717])
    if not any(twin.any_free_draw(built.free, np.asarray(allT[k]), jitter, rng) for k in pick):
        raise SimlocError(f"--jitter {cfg.jitter}: none of {len(pick)} recorded poses could be moved (each of "
                          f"{twin.MAX_DRAWS} draws left the scene's free space or crossed a surface); every frame "
                          f"would be the recorded pose. Use a smaller translation")


def _report_unmoved(cfg: RenderConfig, unmoved: int, total: int, is_twin: bool) -> dict:
    """Say how many poses --jitter could not move (the recorded pose was written); fail when none moved."""
    if total and unmoved == total:
        raise SimlocError(f"--jitter {cfg.jitter}: none of the {total} poses could be moved within the bounds"
                          + (f" with at most --max-unobserved {_max_unobserved(cfg)} of unobserved pixels"
                             if is_twin else ""))
    if unmoved:
        print(f"simloc render: warning: --jitter {cfg.jitter}: {unmoved} of {total} poses could not be moved "
              f"({twin.MAX_DRAWS} draws each); their recorded pose was written (manifest: jitter_unmoved)",
              file=sys.stderr)
    return {"frames": int(unmoved), "of": int(total)}


def _render_into(job, cfg: RenderConfig, spec, plans, mine, identity, rig, replay, n_seq) -> dict:
    out = job.out
    i, n = cfg.shard
    built = build_scene(spec)
    motion = MotionConfig(fps=cfg.fps)
    poses, free_counts = {}, None
    if cfg.poses is not None:
        poses, free_counts = free_space_poses(cfg, spec, built, rig)
    for p in mine:
        if cfg.poses is not None:
            continue
        if replay is not None:
            poses[p.seq] = replay.sequences[p.seq].T_world_cam
        else:
            poses[p.seq] = plan_sequence(built, p.seq - 1, n_seq, p.frames, cfg.seed, motion)
    if cfg.jitter:
        _check_jitter_feasible(cfg, built, poses, mine)
    chunks, skipped = plan_chunks({p.seq: p.frames for p in mine}, CHUNK,
                                  lambda seq, k: frame_complete(out, seq, k))
    tasks = []
    for seq, a, e in chunks:
        T_all = poses[seq]
        tasks.append((seq, a, T_all[a:e], T_all[a - 1] if a > 0 else T_all[a]))

    manifest = {
        "format": "7scenes",
        "simloc_version": simloc.__version__,
        **identity,
        "scene_source": str(spec.source),
        "world_frame": spec.twin.get("world_frame") if spec.twin else f"scene:{spec.name}@{identity['scene_digest']}",
        "twin": {"mesh": str(Path(spec.source).resolve()), "source": spec.twin.get("source"),
                 "world_frame": spec.twin.get("world_frame")} if spec.twin else None,
        "frames_total": sum(p.frames for p in plans),
        "trajectory_world_frames": {str(t): trajectory_world_frame(t) for t in cfg.trajectory} if cfg.trajectory
        else None,
        "foreign_trajectory": bool(cfg.foreign_trajectory),
        "free_space": free_counts,
        "shard": f"{i}/{n}" if n > 1 else None,
        "rendered_sequences": [p.seq for p in plans] if n == 1 else [],
        "files": {"color": "RGB PNG", "depth": "uint16 PNG, mm, 65535 = invalid",
                  "depth.ideal": "uint16 PNG, mm, noise-free, 65535 = nothing hit",
                  "material": "uint8 PNG, bit 1 = IR-absorbing, bit 2 = specular, bit 4 = unobserved (twin: "
                              "no surface)",
                  "pose": "4x4 camera-to-world (OpenCV camera), depth camera"},
        "command": "simloc " + " ".join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith("simloc") else None,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    with _manifest_lock(out, n):
        if n > 1 and (out / "manifest.json").is_file():  # a sibling shard's: keep what it finished
            manifest["rendered_sequences"] = read_manifest(out).get("rendered_sequences", [])
        job.begin(manifest, [p.seq for p in mine])
        if free_counts is not None:  # the sampled views over the twin's floor plan
            atomic_write_bytes(out / FREE_SPACE_FIGURE, free_views.floor_plan_png(
                build_surface_sample(built, cfg.seed), free_views.recording_poses(spec.twin),
                np.concatenate([poses[k] for k in sorted(poses)]), spec.name))
        write_split(out / "TrainSplit.txt", identity["train_sequences"])
        write_split(out / "TestSplit.txt", identity["test_sequences"])
        write_camera_json(out / "camera.json", rig)

    total = sum(len(t[2]) for t in tasks)
    initargs = (built.geometry, cfg.width, cfg.height, cfg.gl, cfg.sensor, cfg.sensor_params, cfg.seed,
                rig.to_json(), str(out), cfg.fps, _view_options(cfg, spec, built))
    t0 = time.perf_counter()
    results: list = []
    bar = show_progress(total=total, unit="frame", desc=f"render {spec.name}", disable=not cfg.progress or total == 0)
    try:
        workers = run_chunks(_render_chunk, tasks, lambda t: len(t[2]), render_workers(cfg),
                             _worker_init, initargs, bar=bar, close=_close_worker, env=WORKER_ENV,
                             results=results)
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    extra = {}
    if cfg.jitter:
        try:
            extra = {"jitter_unmoved": _report_unmoved(cfg, sum(u for _, u in results), total, spec.twin is not None)}
        except SimlocError as e:
            if not job.fresh:
                raise SimlocError(f"{e}; the frames hold the recorded poses and the manifest is marked "
                                  f"incomplete") from None
            clear_listed(out, "simloc render")  # frames of nothing but recorded poses: none is kept
            raise SimlocError(f"{e}; nothing was kept") from None
    with _manifest_lock(out, n):
        if n > 1:
            done = set(read_manifest(out).get("rendered_sequences", [])) | {p.seq for p in mine}
            job.finish(rendered_sequences=sorted(done), complete=done >= {p.seq for p in plans}, **extra)
        else:
            job.finish(**extra)
    return {"out": str(out), "rendered": total, "skipped": skipped, "seconds": seconds,
            "fps": total / seconds if seconds > 0 and total else 0.0, "workers": workers}
