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
from simloc.format import CameraRig, write_camera_json, write_depth_png, write_pose

ROOM = ["--scene", "room", "--frames", "12", "--sequences", "3", "--test-sequences", "1",
        "--width", "64", "--height", "48", "--no-progress", "--workers", "1"]


def _dataset(root, manifest=None, camera=None) -> None:
    """A one-frame dataset as simloc writes it (or with the given manifest / camera.json text)."""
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
