"""Apply a sensor model to a rendered dataset's ideal depth without rendering again.

`degrade_dataset(src, dst, sensor, ...)` reads each frame's depth.ideal.png (and material.png
when present), writes a new depth.png, and links (hard link, else copy) colour, pose, ideal
depth and material, so that a depth-quality study renders once and degrades many times.
Frames are independent (frame_rng(seed, seq, frame, DEGRADE_STREAM)), so the output is the
same bytes whatever the number of workers or interruptions; a frame whose pose file exists in
the output is complete (the pose is linked last), and a rerun continues where one stopped.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import simloc
from simloc.dataset.runner import open_output, plan_chunks, run_chunks
from simloc.errors import SimlocError
from simloc.format import (
    atomic_write_bytes,
    frame_stem,
    read_camera_json,
    read_color,
    read_depth_png,
    read_pose,
    sequence_dir_name,
    write_camera_json,
    write_depth_png,
)
from simloc.format.atomic import link_or_copy
from simloc.format.manifest import read_manifest
from simloc.format.progress import progress as show_progress
from simloc.sensors.base import FrameContext, frame_rng, get_sensor
from simloc.sensors.kinect_v1 import DEGRADE_STREAM
from simloc.sensors.scale import sensor_record, sensor_scale

LINKED = ("color.png", "depth.ideal.png", "material.png")  # pose.txt goes last


@dataclass
class DegradeJob:
    src: Path
    dst: Path
    sensor_name: str
    sensor_params: dict
    seed: int
    K_depth: np.ndarray
    fps: float
    color: bool = False  # hand the frames' colour to the sensor (a registered rig: it is the depth view's)


def read_ideal_depth(path: Path) -> np.ndarray:
    """depth.ideal.png as float32 metres, 0 where nothing was hit (sevenscenes.read_depth_png)."""
    if not path.is_file():
        raise SimlocError(f"{path}: missing; degrade needs the ideal depth (depth.ideal.png)")
    return read_depth_png(path)


def read_material(path: Path, shape) -> np.ndarray | None:
    if not path.is_file():
        return None
    import cv2

    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None or m.shape != tuple(shape) or m.dtype != np.uint8:
        raise SimlocError(f"{path}: cannot read the material mask as a {shape} uint8 image")
    return m


# ---------------------------------------------------------------- worker side

_W: dict = {}


def _init_worker(job: DegradeJob) -> None:
    import cv2

    cv2.setNumThreads(1)
    _W["job"] = job
    _W["sensor"] = get_sensor(job.sensor_name, **job.sensor_params)


def degrade_frames(task: tuple[int, int, int]) -> int:
    """Degrade frames [start, stop) of sequence seq. Returns the number of frames written."""
    seq, start, stop = task
    job: DegradeJob = _W["job"]
    sensor = _W["sensor"]
    sdir, ddir = job.src / sequence_dir_name(seq), job.dst / sequence_dir_name(seq)
    T_prev = None
    if start > 0:
        prev_pose = sdir / f"{frame_stem(start - 1)}.pose.txt"
        T_prev = read_pose(prev_pose) if prev_pose.is_file() else None
    done = 0
    for index in range(start, stop):
        stem = frame_stem(index)
        T = read_pose(sdir / f"{stem}.pose.txt")
        if (ddir / f"{stem}.pose.txt").is_file():
            T_prev = T
            continue
        ideal = read_ideal_depth(sdir / f"{stem}.depth.ideal.png")
        flags = read_material(sdir / f"{stem}.material.png", ideal.shape)
        sc = sensor_scale(sensor, ideal.shape[1], ideal.shape[0])  # the model runs at its native grid
        rgb = sc.to_native(read_color(sdir / f"{stem}.color.png")) if job.color else None
        ctx = FrameContext(K_depth=sc.native_K(job.K_depth), material_flags=sc.to_native(flags), T_world_cam=T,
                           T_world_cam_prev=T_prev, fps=job.fps, seed=job.seed, sequence=seq,
                           frame_index=index, rgb=rgb)
        depth = sc.depth_to_output(sensor.depth(sc.to_native(ideal), ctx,
                                                frame_rng(job.seed, seq, index, DEGRADE_STREAM)))
        write_depth_png(ddir / f"{stem}.depth.png", depth)
        for suffix in LINKED:
            src = sdir / f"{stem}.{suffix}"
            if src.is_file():
                link_or_copy(src, ddir / f"{stem}.{suffix}")
        link_or_copy(sdir / f"{stem}.pose.txt", ddir / f"{stem}.pose.txt")
        T_prev = T
        done += 1
    return done


# ---------------------------------------------------------------- parent side

def degrade_dataset(src: str | os.PathLike, dst: str | os.PathLike, sensor_name: str,
                    sensor_params: dict, workers: int = 2, chunk: int = 25,
                    progress: bool = True) -> dict:
    """Write the degraded dataset at dst. Returns its manifest. Resumes an interrupted run.

    With workers > 1 the workers are spawned (not forked), so a script that calls this must do
    so under `if __name__ == "__main__":`.
    """
    src, dst = Path(src), Path(dst)
    if not src.is_dir():
        raise SimlocError(f"--in {src}: not a folder")
    if dst.resolve() == src.resolve():
        raise SimlocError("--out must differ from --in (degrade never overwrites its input)")
    manifest = read_manifest(src, what="--in to be a dataset written by simloc render")
    if not manifest.get("complete", True):
        raise SimlocError(f"{src}/manifest.json says the dataset is incomplete; finish rendering first")
    sensor = get_sensor(sensor_name, **sensor_params)  # validates name and parameters
    rig = read_camera_json(src / "camera.json")
    color = bool(getattr(sensor, "needs_view_color", lambda: False)())
    if color and not rig.registered:
        raise SimlocError(f"{src}/camera.json: the sensor's appearance hole term reads the colour of the depth "
                          f"camera's view, and this dataset's colour camera is not registered to its depth "
                          f"(render with --rig registered, or switch the term off with off=appearance)")
    seqs = [int(s) for s in manifest["sequences"]]
    frames = {int(k): int(v) for k, v in manifest["frames_per_sequence"].items()}
    for s in seqs:
        first = src / sequence_dir_name(s) / f"{frame_stem(0)}.depth.ideal.png"
        if not first.is_file():
            raise SimlocError(f"{first}: missing; degrade needs the ideal depth (depth.ideal.png)")

    origin = {
        "path": str(src.resolve()),
        "sensor": manifest.get("sensor"),
        "stream": DEGRADE_STREAM,
    }
    origin = json.loads(json.dumps(origin))
    out_manifest = dict(manifest)
    out_manifest.update(
        simloc_version=simloc.__version__,
        sensor=sensor_record(sensor, sensor_scale(sensor, rig.width, rig.height)),
        degraded_from=origin,
        complete=False,
    )
    out_manifest = json.loads(json.dumps(out_manifest))  # the form it has when read back
    def check(out: Path, old: dict | None, empty: bool) -> None:
        if old is not None:
            same = (old.get("degraded_from") == origin and old.get("sensor") == out_manifest["sensor"]
                    and old.get("seed") == manifest["seed"])
            if not same:
                raise SimlocError(f"--out {out}: holds a different dataset (other input or sensor parameters); "
                                  "choose an empty folder")
        elif not empty:
            raise SimlocError(f"--out {out}: not empty and not a degraded dataset; choose an empty folder")

    if dst.exists() and not dst.is_dir():
        raise SimlocError(f"--out {dst}: exists and is not a folder")
    with open_output(dst, "simloc degrade", check) as folder:
        folder.begin(out_manifest, seqs)
        write_camera_json(dst / "camera.json", rig)
        for name in ("TrainSplit.txt", "TestSplit.txt"):
            if (src / name).is_file():
                atomic_write_bytes(dst / name, (src / name).read_bytes())
        tasks, _ = plan_chunks({s: frames[s] for s in seqs}, chunk,
                               lambda s, i: (dst / sequence_dir_name(s) / f"{frame_stem(i)}.pose.txt").is_file())
        total = sum(frames[s] for s in seqs)
        job = DegradeJob(src, dst, sensor_name, {**sensor.params(), "resample": sensor.resample},
                         int(manifest["seed"]), rig.depth.matrix(), float(manifest.get("fps", 30.0)), color)
        todo = sum(b - a for _, a, b in tasks)
        bar = show_progress(total=total, initial=total - todo, unit="frame", desc="degrade", disable=not progress)
        try:
            run_chunks(degrade_frames, tasks, lambda t: t[2] - t[1], workers, _init_worker, (job,), bar=bar)
        finally:
            bar.close()
        return folder.finish()
