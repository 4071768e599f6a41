"""The standing fuzz test of simloc's command line: every bad input in the table ends with exit
status 2, one line on stderr that names the flag or the file, no traceback, and every folder as it
was (the output folder not created, an existing one not touched).

Runs in-process through `simloc.commands.cli.main` (no renderer is ever started: each case fails
before the first frame), so the whole table takes seconds. Add a row for every bad input that
is reported; the issue that added this file lists where the first rows came from.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from simloc.commands.cli import main
from simloc.dataset.reconstruct import mesh_to_ply_bytes
from simloc.format import CameraRig, write_camera_json, write_color_png, write_depth_png, write_pose, write_split

ROOM = ["--scene", "room", "--frames", "12", "--sequences", "3", "--test-sequences", "1",
        "--width", "64", "--height", "48", "--no-progress", "--workers", "1"]


def _dataset(root, manifest=None, camera=None, full=False) -> None:
    """A one-frame dataset as simloc writes it (or with the given manifest / camera.json text);
    full: with colour, depth and split files too (what reconstruct reads)."""
    (root / "seq-01").mkdir(parents=True)
    m = {"format": "7scenes", "simloc_version": "0", "seed": 0, "sequences": [1], "train_sequences": [1],
         "test_sequences": [], "frames_per_sequence": {"1": 1}, "complete": True,
         "sensor": {"name": "ideal", "params": {}}, "fps": 30.0}
    (root / "manifest.json").write_text(json.dumps(m) if manifest is None else manifest)
    if camera is None:
        write_camera_json(root / "camera.json", CameraRig(width=32, height=24))
    else:
        (root / "camera.json").write_text(camera)
    write_depth_png(root / "seq-01" / "frame-000000.depth.ideal.png", np.full((24, 32), 2.0, np.float32))
    write_pose(root / "seq-01" / "frame-000000.pose.txt", np.eye(4))
    if full:  # and a test sequence of one frame
        (root / "seq-02").mkdir()
        write_pose(root / "seq-02" / "frame-000000.pose.txt", np.eye(4))
        for seq in ("seq-01", "seq-02"):
            write_depth_png(root / seq / "frame-000000.depth.png", np.full((24, 32), 2.0, np.float32))
            write_color_png(root / seq / "frame-000000.color.png", np.zeros((24, 32, 3), np.uint8))
        write_depth_png(root / "seq-02" / "frame-000000.depth.ideal.png", np.full((24, 32), 2.0, np.float32))
        write_split(root / "TrainSplit.txt", [1])
        write_split(root / "TestSplit.txt", [2])


def _twin(path, world_frame: str, mesh_name: str | None = None, with_json: bool = True) -> None:
    """A box room written as `simloc reconstruct` writes a twin (PLY with its comment, TWIN.json)."""
    box = trimesh.creation.box((3.0, 3.0, 0.6))  # low: a long jitter leaves it
    box.invert()
    path.write_bytes(mesh_to_ply_bytes(box.vertices, box.faces, np.full((len(box.vertices), 3), 0.5)))
    if with_json:
        path.with_suffix(".json").write_text(json.dumps(
            {"format": "simloc-twin", "mesh": mesh_name or path.name, "world_frame": world_frame,
             "source": {"data": "somewhere", "split": "train"}}))


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Input files the cases point at (never changed by any case)."""
    d = tmp_path_factory.mktemp("inputs")
    mm = trimesh.creation.box((4000, 5000, 2700))
    mm.apply_translation((2000, 2500, 1350))
    mm.invert()
    mm.export(d / "room_mm.ply")
    huge = trimesh.creation.box((1, 1, 1))
    huge.vertices *= 1e30
    huge.export(d / "huge.ply")
    trimesh.creation.box((1, 1, 1)).export(d / "cube.ply")
    (d / "bad.toml").write_text('name = "x"\n[materials.m]\n[room]\nsize = [4, 3, "high"]\n')
    (d / "afile").write_text("not a folder")
    _dataset(d / "ds")
    _dataset(d / "ds_list", manifest="[1, 2]")
    _dataset(d / "ds_int", manifest=json.dumps({"seed": 0, "sequences": [1], "frames_per_sequence": 600}))
    _dataset(d / "ds_cam", camera="[640, 480]")
    _dataset(d / "ds_camfield", camera=json.dumps({"width": 32, "height": 24, "depth": {"fx": "a"}}))
    (d / "notsimloc" / "seq-05").mkdir(parents=True)
    (d / "notsimloc" / "seq-05" / "frame-000000.pose.txt").write_text("a real 7-Scenes frame")
    (d / "notsimloc" / "seq-09").mkdir()
    (d / "notsimloc" / "seq-09" / "mydata.txt").write_text("mine")
    _dataset(d / "full", full=True)
    _twin(d / "twin.ply", "folder:full")  # the twin of `full` (whose manifest names no scene)
    _twin(d / "twin_other.ply", "scene:sim-chess@0123")  # a twin of another world frame
    _twin(d / "orphan.ply", "folder:full", with_json=False)  # its TWIN.json lost
    _twin(d / "renamed.ply", "folder:full", mesh_name="room.ply")  # TWIN.json of another mesh
    return d


# (command line with {i}=inputs folder and {o}=output folder, text the one stderr line must contain)
CASES = [
    # render: numbers out of range or not numbers, at parse time
    ("render {R} --frames 0 --out {o}", "argument --frames"),
    ("render {R} --frames -5 --out {o}", "argument --frames"),
    ("render {R} --frames 1e20 --out {o}", "argument --frames: expected an integer in 1..10000000"),
    ("render {R} --frames 100000000000 --out {o}", "argument --frames"),
    ("render {R} --frames abc --out {o}", "argument --frames"),
    ("render {R} --sequences 0 --out {o}", "argument --sequences: expected an integer in 2..1000, got 0"),
    ("render {R} --sequences 1 --out {o}", "argument --sequences"),
    ("render {R} --test-sequences 0 --out {o}", "argument --test-sequences"),
    ("render {R} --test-sequences 3 --out {o}", "--test-sequences must be between 1 and 2"),
    ("render {R} --focal 0 --out {o}", "argument --focal: expected a number in (0, 1e+06]"),
    ("render {R} --focal nan --out {o}", "argument --focal"),
    ("render {R} --focal inf --out {o}", "argument --focal"),
    ("render {R} --focal -585 --out {o}", "argument --focal"),
    ("render {R} --seed -1 --out {o}", "argument --seed: expected a seed"),
    ("render {R} --seed 1.5 --out {o}", "argument --seed"),
    ("render {R} --width 100000 --out {o}", "argument --width: expected an integer in 16..8192"),
    ("render {R} --width 0 --out {o}", "argument --width"),
    ("render {R} --height 8 --out {o}", "argument --height"),
    ("render {R} --workers -1 --out {o}", "argument --workers"),
    ("render {R} --rig stereo --out {o}", "argument --rig"),
    ("render {R} --shard 3/2 --out {o}", "--shard must be I/N"),
    ("render {R} --shard x --out {o}", "--shard expects I/N"),
    ("render {R} --shard 0/0 --out {o}", "--shard must be I/N"),
    # render: sensors
    ("render {R} --sensor laser --out {o}", "unknown sensor 'laser'"),
    ("render {R} --sensor-param max_depth=abc --out {o}", "--sensor-param max_depth=abc"),
    ("render {R} --sensor ideal --sensor-param max_depth=abc --out {o}", "--sensor-param max_depth=abc: expected"),
    ("render {R} --sensor-param noequals --out {o}", "--sensor-param expects KEY=VALUE"),
    ("render {R} --sensor-param noise_scale=-1 --out {o}", "noise_scale"),
    # render: kinect_v1's appearance hole term (issue 19 §1)
    ("render {R} --sensor-param hole_features=[\"dark\"] --sensor-param hole_coef=[1.0] --out {o}",
     "hole_coef needs 2 numbers"),
    ("render {R} --sensor-param hole_features=[\"shiny\"] --sensor-param hole_coef=[0,1] --out {o}",
     "hole_features must be distinct names"),
    ("render {R} --sensor-param hole_noise=2 --out {o}", "hole_noise must lie in [0, 1]"),
    ("render {R} --sensor-param hole_map={i}/afile --out {o}", "afile: not a hole map"),
    ("render {R} --sensor-param hole_map={i}/nowhere.npz --out {o}", "nowhere.npz: file not found"),
    ("render {R} --sensor-param hole_features=[\"surface\"] --sensor-param hole_coef=[0,1] --out {o}",
     "needs hole_map"),
    # render: scenes and mesh options
    ("render --scene no-such-scene --out {o}", "unknown scene 'no-such-scene'"),
    ("render --scene {i}/missing.toml --out {o}", "missing.toml: scene file not found"),
    ("render --scene {i}/missing.obj --out {o}", "missing.obj: mesh file not found"),
    ("render --scene {i}/bad.toml --out {o}", "bad.toml: key 'room.size'"),
    ("render --scene {i}/room_mm.ply --frames 12 --out {o}",
     "scene is 4000 x 5000 x 2700 units; if it is in millimetres, pass --scale 0.001"),
    ("render --scene {i}/huge.ply --frames 12 --out {o}", "huge.ply: scene is 1e+30 x 1e+30 x 1e+30 units"),
    ("render --scene {i}/cube.ply --scale 0 --out {o}", "argument --scale"),
    ("render --scene {i}/cube.ply --scale nan --out {o}", "argument --scale"),
    ("render --scene {i}/cube.ply --clearance 0 --out {o}", "argument --clearance"),
    ("render --scene {i}/cube.ply --clearance -1 --out {o}", "argument --clearance"),
    ("render --scene {i}/cube.ply --volume-min 0 0 nan --out {o}", "argument --volume-min"),
    ("render {R} --scale 0.001 --out {o}", "--scale: only for mesh-file scenes"),
    ("render {R} --trajectory-align --out {o}", "--trajectory-align needs --trajectory"),
    ("render {R} --trajectory {i}/nowhere --out {o}", "nowhere: trajectory not found"),
    # render: output folders
    ("render {R} --out {i}/afile", "afile: exists and is not a folder"),
    ("render {R} --out {i}/afile/sub", "not writable (" ),
    ("render {R} --resume --force --out {o}", "--resume and --force exclude each other"),
    ("render {R} --out {i}/notsimloc", "exists and is not empty"),
    ("render --scene {i}/cube.ply --frames 12 --out {i}/notsimloc", "exists and is not empty"),
    ("render {R} --force --out {i}/notsimloc", "no manifest.json, so simloc did not write it"),
    ("render {R} --resume --out {i}/notsimloc", "--resume"),
    ("render {R} --resume --out {i}/ds_list", "ds_list/manifest.json: top level: expected an object"),
    ("render {R} --resume --out {i}/ds_int", "field 'frames_per_sequence': expected an object, got 600"),
    ("render {R} --resume --out {i}/ds", "different settings"),
    # render: twins, --jitter, colour effects (issue 23)
    ("render {R} --off nosuch --out {o}", "kinect_v1: unknown effect(s) ['nosuch']"),
    ("render {R} --sensor ideal --off motion_blur --out {o}", "--off motion_blur: the ideal sensor model has no"),
    ("render --scene {i}/twin.ply --trajectory {i}/full --jitter 1e9m,5deg --out {o}",
     "--jitter 1e9m,5deg: 1e+09 m is larger than the scene"),
    ("render --scene {i}/twin.ply --trajectory {i}/full --jitter 50m,5deg --out {o}",
     "--jitter 50m,5deg: 50 m is larger than the scene"),
    ("render --scene {i}/twin.ply --trajectory {i}/full --jitter 2.5m,5deg --out {o}",
     "--jitter 2.5m,5deg: none of 2 recorded poses could be moved"),
    ("render --scene {i}/twin_other.ply --trajectory {i}/full --out {o}",
     "its poses are in world frame 'folder:full', but the twin"),
    ("render --scene {i}/twin_other.ply --trajectory {i}/full/seq-01 --out {o}", "a twin replays poses of its own"),
    ("render --scene {i}/cube.ply --trajectory {i}/full --foreign-trajectory --out {o}",
     "--foreign-trajectory: only for a digital twin"),
    ("render {R} --max-unobserved 0.5 --out {o}", "--max-unobserved: only for a digital twin"),
    ("render --scene {i}/twin.ply --trajectory {i}/full --max-unobserved 2 --out {o}", "argument --max-unobserved"),
    ("render --scene {i}/twin.ply --trajectory {i}/full --copies 1000000000 --out {o}", "argument --copies"),
    ("render --scene {i}/orphan.ply --trajectory {i}/full --out {o}", "orphan.ply: a digital twin (written by "
     "simloc reconstruct) without its orphan.json"),
    ("render --scene {i}/renamed.ply --trajectory {i}/full --out {o}", "renamed.json: field 'mesh' names 'room.ply'"),
    # reconstruct: grids that cannot be fused (issue 23)
    ("reconstruct --data {i}/full --out {o}/t.ply --voxel-size 1e-5 --trunc 1e-4", "GiB of memory are available"),
    ("reconstruct --data {i}/full --out {o}/t.ply --voxel-size 1e6 --trunc 3e6", "--voxel-size 1000000.0: expected "
     "at most 0.5 m"),
    # degrade
    ("degrade --in {i}/nowhere --out {o}", "--in"),
    ("degrade --in {i}/notsimloc --out {o}", "notsimloc/manifest.json: not found"),
    ("degrade --in {i}/ds_list --out {o}", "ds_list/manifest.json: top level"),
    ("degrade --in {i}/ds_int --out {o}", "field 'frames_per_sequence'"),
    ("degrade --in {i}/ds_cam --out {o}", "ds_cam/camera.json: malformed camera description: top level"),
    ("degrade --in {i}/ds_camfield --out {o}", "malformed camera description: field 'depth.fx': expected a number"),
    ("degrade --in {i}/ds --out {i}/ds", "--out must differ from --in"),
    ("degrade --in {i}/ds --out {i}/afile", "afile: exists and is not a folder"),
    ("degrade --in {i}/ds --out {i}/notsimloc", "not empty and not a degraded dataset"),
    ("degrade --in {i}/ds --out {o} --noise-scale nan", "argument --noise-scale"),
    ("degrade --in {i}/ds --out {o} --noise-scale -1", "argument --noise-scale"),
    ("degrade --in {i}/ds --out {o} --workers 0", "argument --workers"),
    ("degrade --in {i}/ds --out {o} --sensor laser", "unknown sensor 'laser'"),
    ("degrade --in {i}/ds --out {o} --sensor-param max_depth=abc", "--sensor-param max_depth=abc"),
    ("degrade --in {i}/ds --out {o} --off nosuch", "nosuch"),
    # info, preview, figure
    ("info {i}/nowhere", "nowhere: no such dataset folder"),
    ("info {i}/ds_list", "ds_list/manifest.json: top level"),
    ("info {i}/ds_int", "field 'frames_per_sequence'"),
    ("preview --views 0 --out {o}/p.png", "argument --views"),
    ("preview --width 100000 --out {o}/p.png", "argument --width"),
    ("preview --seed -1 --out {o}/p.png", "argument --seed"),
    ("preview --scene {i}/cube.ply --scale 0 --out {o}/p.png", "argument --scale"),
    ("preview --scene {i}/room_mm.ply --out {o}/p.png", "if it is in millimetres, pass --scale 0.001"),
    ("preview --out {i}", "is a folder; give the PNG file"),
    ("preview --out {i}/afile/p.png", "afile is not a folder"),
    ("figure conv-depth --data {i}/ds --kernel 0 --out {o}/f.png", "argument --kernel"),
    ("figure conv-depth --data {i}/nowhere --out {o}/f.png", "nowhere"),
]


def _snapshot(*roots) -> dict:
    out = {}
    for root in roots:
        if root.exists():
            out[str(root)] = {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
                              for p in sorted(root.rglob("*"))}
        else:
            out[str(root)] = "absent"
    return out


@pytest.mark.parametrize("line,expected", CASES, ids=[c[0][:60] for c in CASES])
def test_bad_input_exits_2_with_one_line_naming_it(inputs, tmp_path, capsys, line, expected):
    out = tmp_path / "out"
    argv = line.replace("{R}", " ".join(ROOM)).replace("{i}", str(inputs)).replace("{o}", str(out)).split()
    before = _snapshot(inputs, out)
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's usage errors
        rc = e.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, (rc, err)
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert expected in lines[0], lines[0]
    assert _snapshot(inputs, out) == before  # nothing created, nothing touched
