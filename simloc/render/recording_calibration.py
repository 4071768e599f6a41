"""`simloc calibrate --recording DIR`: a depth sensor measured against a real recording through the
recording's own digital twin, the kinect_v1 model fitted to it and written as a sensor profile.

Steps (each frame is measured through a twin fused without it):

1. twins: `--twin` as given; else with `--split test` one twin fused from the training split and
   the test split measured; with `--split all` the recording is cut into blocks of BLOCK frames,
   one twin fused from the even blocks measures the odd ones and one from the odd blocks the even;
2. every `--every`-th measured frame: the twin drawn at its pose with the ideal sensor (the
   reference), the real depth, and the model run on the reference (the simulated depth);
3. the measured frames are split again, by blocks of FIT_BLOCK source frames: the even blocks fit
   the model (simloc.sensors.fit), the odd ones (frames the fit did not see) are reported;
   With one twin (`--split test`, or `--twin`), a hole map is built first from the frames the twin
   was fused from (every HOLE_MAP_EVERY-th: the twin drawn at their poses, their real holes counted
   per 2 cm surface voxel; simloc.sensors.hole_map) and written beside the profile
   (PROFILE.holes.npz), for the appearance term's ``surface`` feature;
4. a synthetic control through the same steps: the default model rendered from the twin at the
   fused frames' poses is fused into a second twin, and the model's frames at the measured poses
   are compared with their true ideal depth and with that second twin's: the difference is the
   pipeline's own error (fusion, rendering, millimetre rounding).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import simloc
from simloc.dataset.reconstruct import ReconstructConfig, reconstruct
from simloc.errors import SimlocError
from simloc.format import (
    FrameRef,
    atomic_write_bytes,
    atomic_write_text,
    frame_stem,
    list_sequence_frames,
    read_color,
    read_depth_png,
    read_pose,
    read_rig,
    sequence_dir_name,
    split_sequences,
    write_split,
)
from simloc.render.job import RenderConfig, render_dataset
from simloc.scene.meshes import twin_json_path
from simloc.sensors.fit import Frame, accumulate, fit_kinect_v1, measure, profile_params
from simloc.sensors.hole_map import HoleMap
from simloc.sensors.kinect_v1 import KinectV1Params
from simloc.sensors.profile import write_profile
from simloc.sensors.residual import DEPTH_BINS, goal_intervals, valid_region

BLOCK = 50  # source frames per twin block with --split all (about 1.7 s of a 30 Hz walk)
FIT_BLOCK = 20  # measured frames alternate between fit and held out in blocks of this many source frames
SPLITS = ("test", "all")
WORK_MARK = ".simloc-calibrate-work"
MIN_COVERAGE = 0.2  # share of the measured pixels where the twin must have a surface
GOALS = {"sd_within": 0.15, "hole_rate_points": 1.5, "hole_iou": 0.45}
HOLE_MAP_EVERY = 1  # fused frames that build the hole map


@dataclass
class RecordingCalibrationConfig:
    recording: str
    out: str  # PROFILE.json
    twin: str | None = None
    split: str = "test"
    figure: str | None = None
    table: str | None = None
    every: int = 4  # measure every N-th frame of the measured split
    seed: int = 0
    control: bool = True
    workers: int = 2
    work: str | None = None  # keep the twins and renders here (default: a temporary folder)
    force: bool = False
    progress: bool = True


def check_config(cfg: RecordingCalibrationConfig) -> None:
    """Every input and output checked before the first expensive step; one SimlocError each."""
    root = Path(cfg.recording)
    if not root.is_dir():
        raise SimlocError(f"--recording {root}: folder not found")
    if cfg.split not in SPLITS:
        raise SimlocError(f"--split {cfg.split!r}: expected one of {', '.join(SPLITS)}")
    for split in ("train", "test") if cfg.split == "test" and cfg.twin is None else ("all",):
        seqs = split_sequences(root, split)  # DatasetFormatError names a missing split file
        if not seqs:
            raise SimlocError(f"{root}: the {split} split lists no sequences")
        for s in seqs:
            if not (root / sequence_dir_name(s)).is_dir():
                raise SimlocError(f"{root / sequence_dir_name(s)}: sequence folder not found "
                                  f"(listed in the {split} split)")
    rig = read_rig(root)
    d = rig.depth
    if d.fx != d.fy or d.cx != rig.width / 2 or d.cy != rig.height / 2:
        raise SimlocError(f"{root}: calibrate --recording draws the twin with fx = fy and the principal point at "
                          f"the image centre; this depth camera has fx {d.fx}, fy {d.fy}, c ({d.cx}, {d.cy})")
    if cfg.twin is not None:
        twin = Path(cfg.twin)
        if twin.suffix.lower() != ".ply" or not twin.is_file():
            raise SimlocError(f"--twin {twin}: expected an existing .ply written by simloc reconstruct")
        if not twin_json_path(twin).is_file():
            raise SimlocError(f"--twin {twin}: {twin_json_path(twin).name} not found beside it "
                              f"(simloc reconstruct writes both)")
    if cfg.every < 1:
        raise SimlocError(f"--every {cfg.every}: expected a positive integer")
    check_outputs(cfg)


def hole_map_path(out: str | Path) -> Path:
    """Where the hole map goes: beside the profile, PROFILE.holes.npz."""
    return Path(out).with_suffix(".holes.npz")


def check_outputs(cfg: RecordingCalibrationConfig) -> None:
    outputs = [("--out", cfg.out, ".json"), ("--figure", cfg.figure, ".png"), ("--table", cfg.table, ".md")]
    if Path(cfg.out).suffix.lower() == ".json" and hole_map_path(cfg.out).exists() and not cfg.force:
        raise SimlocError(f"--out {cfg.out}: its hole map {hole_map_path(cfg.out)} exists; use --force to replace it")
    for flag, path, suffix in outputs:
        if path is None:
            continue
        p = Path(path)
        if p.suffix.lower() != suffix:
            raise SimlocError(f"{flag} {p}: expected a {suffix} file name")
        if p.is_dir():
            raise SimlocError(f"{flag} {p} is a folder; expected a {suffix} file name")
        if p.exists() and not cfg.force:
            raise SimlocError(f"{flag} {p} exists; use --force to replace it")
        parent = p.parent if str(p.parent) else Path(".")
        if parent.exists() and not os.access(parent, os.W_OK):
            raise SimlocError(f"{flag} {p}: folder {parent} is not writable")


# ---------------------------------------------------------------- frames and twins

def _frames(root: Path, split: str) -> list[FrameRef]:
    return [r for s in split_sequences(root, split) for r in list_sequence_frames(root / sequence_dir_name(s), s)]


def _block_dataset(root: Path, refs: list[FrameRef], dst: Path) -> list[list[FrameRef]]:
    """A dataset of links whose sequences are the BLOCK-frame blocks of `refs` (in order), even
    blocks in TrainSplit.txt, odd ones in TestSplit.txt; camera.json linked when the source has one.
    Returns the blocks' source frames."""
    blocks = [refs[i:i + BLOCK] for i in range(0, len(refs), BLOCK)]
    dst.mkdir(parents=True)
    for k, block in enumerate(blocks, start=1):
        d = dst / sequence_dir_name(k)
        d.mkdir()
        for j, r in enumerate(block):
            for src in (r.pose_path, r.depth_path, r.color_path):
                os.symlink(src.resolve(), d / (frame_stem(j) + src.name[len(r.stem.name):]))
    write_split(dst / "TrainSplit.txt", [k for k in range(1, len(blocks) + 1) if k % 2 == 1])
    write_split(dst / "TestSplit.txt", [k for k in range(1, len(blocks) + 1) if k % 2 == 0])
    if (root / "camera.json").is_file():
        os.symlink((root / "camera.json").resolve(), dst / "camera.json")
    return blocks


def _fuse(data: Path, split: str, out: Path, progress: bool) -> Path:
    reconstruct(ReconstructConfig(data=str(data), out=str(out), split=split, progress=progress))
    return out


def _render_at(scene: Path, refs: list[FrameRef], out: Path, sensor: str, rig, workers: int, seed: int,
               progress: bool) -> list[Path]:
    """The scene drawn at the poses of `refs` (one sequence per source sequence); returns the
    rendered frame stems in the order of `refs`."""
    poses = out.parent / (out.name + "-poses")
    groups: dict[int, list[FrameRef]] = {}
    for r in refs:
        groups.setdefault(r.sequence, []).append(r)
    dirs, stems = [], {}
    for k, (seq, rs) in enumerate(groups.items(), start=1):
        d = poses / sequence_dir_name(seq)
        d.mkdir(parents=True, exist_ok=True)
        for j, r in enumerate(rs):
            shutil.copyfile(r.pose_path, d / f"{frame_stem(j)}.pose.txt")
            stems[(r.sequence, r.index)] = out / sequence_dir_name(k) / frame_stem(j)
        dirs.append(str(d))
    render_dataset(RenderConfig(scene=str(scene), trajectory=dirs, sensor=sensor, out=str(out), seed=seed,
                                width=rig.width, height=rig.height, focal=rig.depth.fx, rig="registered",
                                workers=workers,
                                progress=progress, force=True))
    return [stems[(r.sequence, r.index)] for r in refs]


def _stem_file(stem: Path, suffix: str) -> Path:
    return stem.with_name(stem.name + suffix)


@dataclass
class Measured:
    """One measured frame: its source, its reference stem and whether the fit sees it."""

    ref: FrameRef
    twin_stem: Path
    fit: bool
    fused: list  # the source frames the twin measuring it was fused from


def plan_twins(cfg: RecordingCalibrationConfig, work: Path) -> list[tuple[Path, list[FrameRef], list[FrameRef]]]:
    """[(twin, fused frames, measured frames)] (see the module docstring)."""
    root = Path(cfg.recording)
    if cfg.twin is not None:
        measured = _frames(root, cfg.split)
        return [(Path(cfg.twin), [], measured)]
    if cfg.split == "test":
        twin = _fuse(root, "train", work / "twin-train.ply", cfg.progress)
        return [(twin, _frames(root, "train"), _frames(root, "test"))]
    blocks = _block_dataset(root, _frames(root, "all"), work / "blocks")
    even = [r for k, b in enumerate(blocks) if k % 2 == 0 for r in b]
    odd = [r for k, b in enumerate(blocks) if k % 2 == 1 for r in b]
    twin_even = _fuse(work / "blocks", "train", work / "twin-even-blocks.ply", cfg.progress)
    twin_odd = _fuse(work / "blocks", "test", work / "twin-odd-blocks.ply", cfg.progress)
    return [(twin_even, even, odd), (twin_odd, odd, even)]


def _load(m: Measured, rig) -> Frame:
    K = rig.depth.matrix()
    ref = read_depth_png(_stem_file(m.twin_stem, ".depth.ideal.png"))
    real = read_depth_png(m.ref.depth_path, rig.depth_scale)
    rgb = read_color(_stem_file(m.twin_stem, ".color.png"))  # the twin's colour, registered to the depth
    return Frame(ref, real, K, key=m.ref.sequence * 1_000_000 + m.ref.index, rgb=rgb,
                 T_world_cam=read_pose(m.ref.pose_path))


def _plan_hole_map(plans, rig, work: Path, cfg: RecordingCalibrationConfig, log) -> Path | None:
    """The hole map of the one twin that measures every frame (None with --split all's two twins, or
    when a given twin's source frames are not here)."""
    if len(plans) != 1:
        log("no hole map: --split all measures through two twins (give --split test or --twin for one)")
        return None
    twin, fused, _ = plans[0]
    try:
        fused = fused or _twin_source_frames(twin)
    except SimlocError as e:
        log(f"no hole map: {e}")
        return None
    return build_hole_map(twin, fused[::HOLE_MAP_EVERY], rig, work, cfg) if fused else None


def build_hole_map(twin: Path, fused: list[FrameRef], rig, work: Path, cfg: RecordingCalibrationConfig) -> Path:
    """The twin's hole map from `fused` (its own source frames): the twin drawn at their poses, each
    frame's real holes counted on the pixels where the twin has a surface. Returns its path in `work`."""
    stems = _render_at(twin, fused, work / "hole-map-views", "ideal", rig, cfg.workers, cfg.seed, cfg.progress)
    K = rig.depth.matrix()

    def views():
        for r, st in zip(fused, stems):
            ref = read_depth_png(_stem_file(st, ".depth.ideal.png"))
            covered = (ref > 0) & valid_region(ref.shape)
            real = read_depth_png(r.depth_path, rig.depth_scale)
            yield ref, (real <= 0) & covered, covered, K, read_pose(r.pose_path)

    path = work / "hole-map.npz"
    HoleMap.build(views()).save(path)
    return path


# ---------------------------------------------------------------- control

def _added(alone: list[float], through: list[float]) -> list[float]:
    """The spread (mm) a step adds in quadrature, per bin: sqrt(through^2 - alone^2), >= 0."""
    return [float(np.sqrt(max(b**2 - a**2, 0.0))) if np.isfinite(a) and np.isfinite(b) else float("nan")
            for a, b in zip(alone, through)]


def synthetic_control(twin: Path, fused: list[FrameRef], measured: list[FrameRef], rig, work: Path,
                      cfg: RecordingCalibrationConfig) -> dict:
    """The default model against a twin of its own renders (see the module docstring)."""
    sim_rec = work / "control-recording"
    _render_at(twin, fused, sim_rec, "kinect_v1", rig, cfg.workers, cfg.seed, cfg.progress)
    twin2 = work / "control-twin.ply"
    # one replayed sequence is written as a test sequence, and TrainSplit.txt is then empty
    split = "all" if (sim_rec / "TrainSplit.txt").read_text().split() else "test"
    reconstruct(ReconstructConfig(data=str(sim_rec), out=str(twin2), split=split, progress=cfg.progress))
    sim_meas = _render_at(twin, measured, work / "control-measured", "kinect_v1", rig, cfg.workers, cfg.seed + 1,
                          cfg.progress)
    twin2_meas = _render_at(twin2, measured, work / "control-twin-measured", "ideal", rig, cfg.workers, cfg.seed,
                            cfg.progress)
    K = rig.depth.matrix()
    truth, through = [], []
    for k, (a, b) in enumerate(zip(sim_meas, twin2_meas)):
        sim = read_depth_png(_stem_file(a, ".depth.png"))
        truth.append(Frame(read_depth_png(_stem_file(a, ".depth.ideal.png")), sim, K, key=k))
        through.append(Frame(read_depth_png(_stem_file(b, ".depth.ideal.png")), sim, K, key=k))
    s_truth, _ = measure(truth, None, cfg.seed)
    s_through, _ = measure(through, None, cfg.seed)
    # hole-mask IoU of the model's frames against the model run on the second twin, as real is compared
    s_iou, _ = measure(through, KinectV1Params(), cfg.seed, variogram=False, against=[f.depth for f in through])
    return {"frames": len(truth), "truth": s_truth, "through_twin": s_through,
            "added_sd_mm": _added(s_truth["sd_mm"], s_through["sd_mm"]),
            "added_sd_mm_angle": _added(s_truth["sd_mm_angle"], s_through["sd_mm_angle"]),
            "hole_iou_model_vs_model": s_iou["hole_iou"],
            "twin_fused_frames": len(fused)}


# ---------------------------------------------------------------- the command

def calibrate_recording(cfg: RecordingCalibrationConfig, log=print) -> dict:
    """Run the calibration; writes cfg.out (the profile) and the table and figure when asked.
    Returns the report (also stored under the profile's `measured`)."""
    check_config(cfg)
    root = Path(cfg.recording)
    rig = read_rig(root)
    t0 = time.perf_counter()
    tmp = None
    if cfg.work is None:
        tmp = tempfile.TemporaryDirectory(prefix="simloc-calibrate-")
        work = Path(tmp.name)
    else:
        work = Path(cfg.work)
        if work.exists() and any(work.iterdir()):
            if not (work / WORK_MARK).is_file():
                raise SimlocError(f"--work {work} is not empty and not a simloc calibrate work folder; "
                                  f"give an empty or new folder")
            if not cfg.force:
                raise SimlocError(f"--work {work} holds an earlier calibration; use --force to replace it")
            shutil.rmtree(work)
        work.mkdir(parents=True, exist_ok=True)
        (work / WORK_MARK).write_text("twins and renders of simloc calibrate --recording; safe to delete\n")
    try:
        plans = plan_twins(cfg, work)
        measured: list[Measured] = []
        for k, (twin, fused, refs) in enumerate(plans):
            refs = refs[:: cfg.every]
            stems = _render_at(twin, refs, work / f"reference-{k}", "ideal", rig, cfg.workers, cfg.seed, cfg.progress)
            for r, st in zip(refs, stems):
                measured.append(Measured(r, st, fit=(r.index // FIT_BLOCK) % 2 == 0, fused=fused))
        hole_map = _plan_hole_map(plans, rig, work, cfg, log)
        fit_frames = [_load(m, rig) for m in measured if m.fit]
        eval_frames = [_load(m, rig) for m in measured if not m.fit]
        if len(fit_frames) < 3 or len(eval_frames) < 3:
            raise SimlocError(f"{root}: {len(fit_frames)} frames to fit and {len(eval_frames)} to evaluate; "
                              f"need at least 3 each (lower --every, or measure --split all)")
        covered = np.mean([float((f.ref > 0).mean()) for f in fit_frames + eval_frames])
        if covered < MIN_COVERAGE:
            raise SimlocError(f"{root}: the twin covers {100 * covered:.1f} % of the measured frames' pixels "
                              f"(need {100 * MIN_COVERAGE:.0f} %): the measured poses look where the fused frames "
                              f"did not (try --split all, or a twin fused from frames that saw the same place)")
        log(f"measuring {len(fit_frames)} frames to fit, {len(eval_frames)} held out "
            f"(every {cfg.every}-th frame, alternating blocks of {FIT_BLOCK})")
        base = KinectV1Params(hole_map=None if hole_map is None else str(hole_map))
        params, notes = fit_kinect_v1(fit_frames, seed=cfg.seed, base=base, log=log)
        report = evaluate(eval_frames, params, cfg.seed)
        report["real"]["hole_iou_next_frame"] = _next_frame_iou(root, [m for m in measured if not m.fit],
                                                                eval_frames, rig)
        report["fit"] = {k: v for k, v in notes.items() if k != "real_fit_frames"}
        report["fit"]["real_on_fit_frames"] = notes["real_fit_frames"]
        if cfg.control:
            twin, fused, refs = plans[0]
            if not fused:  # a given twin: its fused frames are those of its TWIN.json source split
                fused = _twin_source_frames(twin)
            report["control"] = synthetic_control(twin, fused, refs[:: cfg.every], rig, work, cfg)
        report["source"] = {"recording": str(root.resolve()), "split": cfg.split, "every": cfg.every,
                            "twin": cfg.twin or "fused by simloc calibrate", "block": BLOCK, "fit_block": FIT_BLOCK,
                            "fit_frames": len(fit_frames), "eval_frames": len(eval_frames),
                            "seed": cfg.seed, "simloc_version": simloc.__version__,
                            "hole_map": None if hole_map is None else hole_map_path(cfg.out).name,
                            "hole_map_every": HOLE_MAP_EVERY,
                            "seconds": round(time.perf_counter() - t0, 1)}
        if cfg.table:
            Path(cfg.table).parent.mkdir(parents=True, exist_ok=True)
            from simloc.render.recording_report import table_markdown

            atomic_write_text(cfg.table, table_markdown(report))
        if cfg.figure:
            from simloc.render.recording_report import figure

            Path(cfg.figure).parent.mkdir(parents=True, exist_ok=True)
            figure(report, eval_frames, params, cfg.seed, cfg.figure)
        Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
        stored = profile_params(params)
        if hole_map is not None and "surface" in params.hole_features:
            atomic_write_bytes(hole_map_path(cfg.out), hole_map.read_bytes())
            stored["hole_map"] = hole_map_path(cfg.out).name  # beside the profile, found relative to it
        write_profile(cfg.out, "kinect_v1", stored, report["source"],
                      {k: v for k, v in report.items() if k != "source"})
        return report
    finally:
        if tmp is not None:
            tmp.cleanup()


def _next_frame_iou(root: Path, held: list[Measured], frames: list[Frame], rig) -> float:
    """Mean hole-mask IoU of each held-out real frame against the next frame of its sequence (1/30 s
    later, nearly the same pose), on the frame's covered pixels: how far the real sensor repeats its
    own holes, a reference for what a model's holes can overlap."""
    nxt = {(r.sequence, r.index): r for r in _frames(root, "all")}
    ious = []
    for m, f in zip(held, frames):
        r = nxt.get((m.ref.sequence, m.ref.index + 1))
        if r is None:
            continue
        c = f.m().covered
        a, b = (f.depth <= 0) & c, (read_depth_png(r.depth_path, rig.depth_scale) <= 0) & c
        union = int((a | b).sum())
        if union:
            ious.append(int((a & b).sum()) / union)
    return float(np.mean(ious)) if ious else float("nan")


def _twin_source_frames(twin: Path) -> list[FrameRef]:
    import json

    info = json.loads(twin_json_path(twin).read_text())
    src = info.get("source", {}) if isinstance(info, dict) else {}
    data, split = src.get("data"), src.get("split", "train")
    if not data or not Path(data).is_dir():
        raise SimlocError(f"{twin_json_path(twin)}: source.data {data!r} is not a folder here; the synthetic control "
                          f"needs the frames the twin was fused from (or pass --no-control)")
    return _frames(Path(data), split)


def evaluate(frames: list[Frame], params: KinectV1Params, seed: int) -> dict:
    """Real, default model and calibrated model on `frames` (held out from the fit), side by side;
    the models' hole IoU against the real holes and against another draw of themselves."""
    real_holes = [f.depth for f in frames]
    real_acc, _ = accumulate(frames, None, seed)
    out = {"real": real_acc.summary(), "depth_bins_m": [list(b) for b in DEPTH_BINS]}
    accs = {}
    for name, p in (("default", KinectV1Params()), ("calibrated", params)):
        accs[name], depths = accumulate(frames, p, seed, against=real_holes)
        s = accs[name].summary()
        s2, _ = measure(frames, p, seed, variogram=False, draw=1, against=depths)
        s["hole_iou_model_vs_model"] = s2["hole_iou"]
        out[name] = s
    out["goals"] = goals(out)
    for name, iv in goal_intervals(real_acc, accs, seed).items():
        out["goals"][name]["intervals"] = iv
    return out


def goals(rep: dict) -> dict:
    """The issue's goals for the calibrated model on held-out frames: sd within 15 % of real in every
    depth bin, hole rate within 1.5 points, hole-mask IoU >= 0.45; and the same for the default."""
    out = {}
    for name in ("default", "calibrated"):
        s, r = rep[name], rep["real"]
        ratios = [a / b if np.isfinite(a) and np.isfinite(b) and b > 0 else float("nan")
                  for a, b in zip(s["sd_mm"], r["sd_mm"])]
        sd_ok = all(abs(x - 1.0) <= GOALS["sd_within"] for x in ratios if np.isfinite(x))
        dr = 100 * (s["hole_rate"] - r["hole_rate"])
        out[name] = {"sd_ratio": ratios, "sd_within_15pc": bool(sd_ok),
                     "hole_rate_diff_points": dr, "hole_rate_ok": bool(abs(dr) <= GOALS["hole_rate_points"]),
                     "hole_iou": s["hole_iou"], "hole_iou_ok": bool(s["hole_iou"] >= GOALS["hole_iou"])}
    return out
