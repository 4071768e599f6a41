"""Depth conditions of a real recording, by counterfactual: each frame keeps its colour and pose,
its depth is replaced by a digital twin's depth rendered at that pose through a named sensor.

`fusionloc study --data REAL --twin TWIN.ply --depth real,twin:ideal,twin:kinect_v1@2,...`:
- `real`: the dataset as it is (the depth as captured);
- `twin:SENSOR_SPEC`: the twin (`simloc reconstruct`, fused from training frames only) drawn at
  every frame's pose in the recording's depth camera (`simloc render --scene TWIN --trajectory REAL
  --rig registered --sensor ideal`, once per study: the depth camera, with the colour drawn in it for
  sensors that read it), then through the sensor model (`simloc degrade`, or
  a stereo render for `twin:stereo`); SENSOR_SPEC is the study's sensor grammar (`ideal`,
  `kinect_v1@2`, `kinect_v1:profile=PATH`, `stereo`, ...).

The condition's dataset holds hard links to the real colour and pose files under the real frame
names and split files, and the twin's depth. Where the twin has no surface its depth is 0 (a hole);
the share of such pixels is recorded (manifest `counterfactual.twin_no_surface_share`, and the
study's `twin_no_surface` column). The renderer runs in child processes: fusionloc's library never
imports it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from fusionloc.errors import FusionlocError
from simloc.format import (
    atomic_write_json,
    list_sequence_frames,
    read_depth_png,
    read_pose,
    read_rig,
    sequence_dir_name,
    split_sequences,
    world_frame_of,
)
from simloc.format.atomic import link_or_copy

COUNTERFACTUAL_FORMAT = "fusionloc-counterfactual-depth/1"
POSE_TOLERANCE = 1e-6  # the twin render replays the recorded poses: they must come back as written


class TwinConditionError(FusionlocError, ValueError):
    pass


def read_twin(twin: str | Path, data: str | Path) -> dict:
    """TWIN.json of the digital twin `twin`, checked against the recording `data` as far as the files
    allow: a readable mesh with its TWIN.json, in `data`'s world frame, fused from none of `data`'s
    test sequences, with the recording's depth camera. Returns TWIN.json; raises one clear error."""
    from simloc.errors import SimlocError
    from simloc.scene.meshes import read_twin_info, twin_json_path

    twin, data = Path(twin), Path(data)
    if not twin.is_file():
        raise TwinConditionError(f"--twin {twin}: {'is a folder' if twin.is_dir() else 'file not found'}; "
                                 "expected a digital twin (a mesh written by simloc reconstruct)")
    _check_mesh_header(twin)
    try:
        info = read_twin_info(twin)
    except SimlocError as e:
        raise TwinConditionError(f"--twin: {e}") from None
    if info is None:
        raise TwinConditionError(f"--twin {twin}: not a digital twin (no {twin_json_path(twin).name} in the "
                                 "simloc-twin format beside it); make one with `simloc reconstruct --data "
                                 f"{data} --split train --out TWIN.ply`")
    want = world_frame_of(data)
    if info["world_frame"] != want:
        raise TwinConditionError(f"--twin {twin}: the twin is in world frame {info['world_frame']!r} (its source "
                                 f"{info['source'].get('data')}), but --data {data} is in {want!r}: a twin of "
                                 "another recording cannot stand in for this one's depth")
    test = set(split_sequences(data, "test"))
    fused = info["source"].get("sequences")
    split = info["source"].get("split")
    leaked = sorted(test & {int(s) for s in fused}) if isinstance(fused, list) else []
    if leaked or (fused is None and split in ("test", "all")):
        what = f"sequence(s) {leaked}" if leaked else f"its {split!r} split"
        raise TwinConditionError(f"--twin {twin}: fused from {what} of {data}, which --data tests on; the twin "
                                 "must be fused from training frames only (simloc reconstruct --split train)")
    cam = info.get("camera")
    if isinstance(cam, dict) and isinstance(cam.get("depth"), dict):
        rig = read_rig(data)
        d = cam["depth"]
        sx, sy = rig.width / float(cam.get("width", rig.width)), rig.height / float(cam.get("height", rig.height))
        got = np.array([d.get("fx", 0), d.get("fy", 0), d.get("cx", 0), d.get("cy", 0)], float) * [sx, sy, sx, sy]
        want_k = np.array([rig.depth.fx, rig.depth.fy, rig.depth.cx, rig.depth.cy])
        if not np.allclose(got, want_k, rtol=1e-3, atol=1e-3):
            raise TwinConditionError(f"--twin {twin}: its depth camera (fx, fy, cx, cy) = {got.round(2).tolist()} "
                                     f"is not --data's {want_k.round(2).tolist()} ({data / 'camera.json'} or the "
                                     "7-Scenes default): not a twin of this recording's rig")
    return info


def _check_mesh_header(path: Path) -> None:
    """A PLY twin opens and declares triangles (read from its header only: cheap)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError as e:
        raise TwinConditionError(f"--twin {path}: cannot read ({e.strerror or e})") from None
    if path.suffix.lower() != ".ply":
        return
    header = head.split(b"end_header", 1)
    faces = [ln.split() for ln in header[0].splitlines() if ln.startswith(b"element face")]
    if not head.startswith(b"ply") or len(header) < 2 or not faces or len(faces[0]) < 3 \
            or not faces[0][2].isdigit() or int(faces[0][2]) == 0:
        raise TwinConditionError(f"--twin {path}: not a readable triangle mesh (a PLY header with 'element face N', "
                                 "N > 0, then 'end_header'); expected a twin written by simloc reconstruct")


def _run_simloc(args: list[str]) -> None:
    cmd = [sys.executable, "-m", "simloc", *args]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        last = p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"exit status {p.returncode}"
        raise TwinConditionError(f"`simloc {' '.join(args)}` failed: {last}")


def _complete(root: Path) -> bool:
    m = root / "manifest.json"
    try:
        return m.is_file() and bool(json.loads(m.read_text()).get("complete"))
    except (OSError, ValueError):
        return False


def render_twin(data: Path, twin: Path, out: Path, sensor: str, workers: int = 2, rig_name: str = "source") -> Path:
    """The twin drawn at every pose of `data` (all its sequences) at the recording's size, through
    `sensor` (ideal or stereo), in the recording's rig (`source`) or with the colour drawn in the depth
    camera (`registered`: the same depth bytes); a finished render is reused, an interrupted one resumed."""
    if _complete(out):
        return out
    rig = read_rig(data)
    args = ["render", "--scene", str(twin), "--trajectory", str(data), "--sensor", sensor, "--rig", rig_name,
            "--width", str(rig.width), "--height", str(rig.height), "--out", str(out),
            "--workers", str(workers), "--no-progress"]
    if out.exists():
        args.append("--resume")
    _run_simloc(args)
    return out


def degrade_twin(render: Path, cond, out: Path, workers: int = 2) -> Path:
    """The twin's ideal render through a sensor model (`simloc degrade`), made once."""
    if _complete(out):
        return out
    args = ["degrade", "--in", str(render), "--out", str(out), "--sensor", cond.sensor, "--workers", str(workers)]
    if cond.noise_scale is not None:
        args += ["--noise-scale", str(cond.noise_scale)]
    if cond.off:
        args += ["--off", *cond.off]
    if cond.near_mode:
        args.append("--near-mode")
    if cond.profile is not None:
        args += ["--sensor-profile", str(cond.profile)]
    _run_simloc(args)
    return out


def no_surface_share(render: Path, data: Path, split: str) -> float:
    """Share of the pixels of `split`'s frames where the twin has no surface (its depth.ideal.png is 0)."""
    hit = total = 0
    for s in split_sequences(data, split):
        for ref in list_sequence_frames(render / sequence_dir_name(s), s):
            d = read_depth_png(ref.stem.with_name(ref.stem.name + ".depth.ideal.png"))
            hit += int((d == 0).sum())
            total += d.size
    return hit / total if total else float("nan")


def assemble(data: Path, depth_from: Path, render: Path, out: Path, cond, info: dict, twin: Path) -> Path:
    """The counterfactual dataset at `out`: `data`'s split files, camera.json, colour and pose files
    (hard links, under their own names) with the depth of `depth_from` (same frame names, checked
    to be at the same poses). Written frame by frame, the manifest (complete) last."""
    if _complete(out):
        return out
    out.mkdir(parents=True, exist_ok=True)
    for name in ("TrainSplit.txt", "TestSplit.txt", "camera.json"):
        if (data / name).is_file():
            link_or_copy(data / name, out / name)
    seqs = split_sequences(data, "all")
    frames = {}
    for s in seqs:
        refs = list_sequence_frames(data / sequence_dir_name(s), s)
        (out / sequence_dir_name(s)).mkdir(exist_ok=True)
        for ref in refs:
            rel = f"{sequence_dir_name(s)}/{ref.stem.name}"
            depth = depth_from / f"{rel}.depth.png"
            pose = depth_from / f"{rel}.pose.txt"
            if not depth.is_file() or not pose.is_file():
                raise TwinConditionError(f"{depth_from}: no {rel}.depth.png / .pose.txt for the recording's frame "
                                         f"{ref.name}: the twin render does not hold the recording's frames")
            T_real, T_twin = read_pose(ref.pose_path), read_pose(pose)
            if not np.allclose(T_real, T_twin, atol=POSE_TOLERANCE):
                raise TwinConditionError(f"{pose}: the twin was drawn at another pose than {ref.pose_path} "
                                         f"(max difference {np.abs(T_real - T_twin).max():.2e})")
            colour = ref.color_path
            link_or_copy(colour, out / sequence_dir_name(s) / colour.name)
            link_or_copy(depth, out / f"{rel}.depth.png")
            link_or_copy(ref.pose_path, out / f"{rel}.pose.txt")
        frames[str(s)] = len(refs)
    manifest = {
        "format": COUNTERFACTUAL_FORMAT, "seed": 0, "sequences": seqs, "frames_per_sequence": frames,
        "train_sequences": split_sequences(data, "train"), "test_sequences": split_sequences(data, "test"),
        "scene": Path(data).resolve().name, "world_frame": world_frame_of(data),
        "sensor": {"name": cond.label, "twin_sensor": cond.sensor},
        "counterfactual": {
            "condition": cond.label, "colour_and_poses_from": str(Path(data).resolve()),
            "depth_from": str(Path(depth_from).resolve()), "twin": str(Path(twin).resolve()),
            "twin_source": info.get("source"),
            "twin_no_surface_share": {split: no_surface_share(render, data, split) for split in ("train", "test")},
        },
        "complete": True,
    }
    atomic_write_json(out / "manifest.json", manifest)
    return out


IDEAL_RENDER = "_twin-render-ideal-registered"


def make_twin_dataset(data: Path, twin: Path, cond, datasets: Path, out: Path, workers: int = 2) -> Path:
    """The dataset of condition `twin:...` at `out` (made once; the twin's renders shared between
    conditions under `datasets/_twin-render-*`)."""
    if _complete(out):
        return out
    info = read_twin(twin, data)
    # Drawn with the colour in the depth camera (--rig registered): the depth is the same as in the
    # recording's rig, and a sensor whose holes follow the surface's colour (kinect_v1's appearance
    # term, as in a calibrated profile) reads the colour of the depth camera's view from it. The
    # condition's colour is the recording's own (assemble), never this render's.
    with _shared(datasets, IDEAL_RENDER):
        ideal = render_twin(data, twin, datasets / IDEAL_RENDER, "ideal", workers, rig_name="registered")
    if cond.sensor == "ideal" and cond.noise_scale is None and not cond.off and not cond.near_mode \
            and cond.profile is None:
        depth_from = ideal
    elif cond.sensor == "stereo":
        with _shared(datasets, "_twin-render-stereo"):
            depth_from = render_twin(data, twin, datasets / "_twin-render-stereo", "stereo", workers)
    else:
        depth_from = degrade_twin(ideal, cond, datasets / f"_twin-depth-{cond.slug}", workers)
    return assemble(data, depth_from, ideal, out, cond, info, twin)


def _shared(datasets: Path, name: str):
    """The lock on a render that several conditions (and shards of one study) share: one process
    makes it while the others wait, then they reuse it."""
    from simloc.format.lock import acquire

    return acquire(datasets, "fusionloc study (rendering the twin)", name=f".simloc-{name}.lock", wait=True)


def twin_row(ds: Path) -> dict:
    """What a counterfactual dataset adds to a study row: the share of test pixels with no twin surface."""
    try:
        m = json.loads((ds / "manifest.json").read_text())
    except (OSError, ValueError):
        return {}
    share = (m.get("counterfactual") or {}).get("twin_no_surface_share") or {}
    return {"twin_no_surface": share.get("test")} if "test" in share else {}
