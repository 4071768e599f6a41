"""Depth conditions of a recording by counterfactual (`fusionloc study --twin TWIN.ply --depth real,twin:...`).

A mesh room with a box in it is rendered with Kinect v1 depth in the 7-Scenes rig (colour and depth
cameras apart): that is the "recording". Its twin is the same mesh without one wall, with a TWIN.json
as simloc reconstruct writes it: so the twin's ideal depth must equal the recording's own ideal depth
wherever the twin has a surface, and be 0 (a hole) exactly where the recording sees the missing wall.
"""

from __future__ import annotations

import csv
import json
import warnings

import numpy as np
import pytest

from fusionloc.commands.cli import main
from fusionloc.data.reader import SevenScenesReader
from fusionloc.experiments.study import (
    DEFAULT_DEPTH,
    StudyError,
    make_condition_dataset,
    parse_condition,
    split_conditions,
)
from fusionloc.experiments.study_results import dose_of, short_label
from fusionloc.experiments.study_twin import TwinConditionError, read_twin
from simloc.format import list_sequence_frames, read_camera_json, read_depth_png, read_pose, world_frame_of
from tests.conftest import run_main

WALL_X = 1.6  # the wall the twin lacks: x = +1.6 m
TINY = ["--backbone", "resnet18", "--pretrained", "none", "--feat-dim", "16", "--fusion-dim", "16",
        "--point-net", "small", "--points", "64", "--image-size", "32", "--batch-size", "4", "--workers", "0",
        "--lr", "1e-3", "--epochs", "1", "--no-progress", "--threads", "1"]


def _room(full: bool = True):
    import trimesh

    room = trimesh.creation.box(extents=(2 * WALL_X, 3.0, 2.4))
    room.apply_translation((0.0, 0.0, 1.2))
    if not full:  # drop the two triangles of the x = +WALL_X wall
        keep = ~np.all(np.isclose(room.vertices[room.faces][:, :, 0], WALL_X), axis=1)
        room = trimesh.Trimesh(room.vertices, room.faces[keep], process=False)
    block = trimesh.creation.box(extents=(0.5, 0.6, 0.9))
    block.apply_translation((-0.5, 0.5, 0.45))
    return trimesh.util.concatenate([room, block])


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """(recording folder, twin path): 2 sequences x 8 frames at 80x60, the second one the test one."""
    root = tmp_path_factory.mktemp("twin-study")
    _room().export(root / "room.ply")
    rec = root / "rec"
    run_main("render", "--scene", root / "room.ply", "--sensor", "kinect_v1", "--rig", "7scenes", "--frames", 16,
            "--sequences", 2, "--test-sequences", 1, "--width", 80, "--height", 60, "--seed", 4, "--out", rec,
            "--workers", 1, "--no-progress")
    twin = root / "twin" / "room.ply"
    twin.parent.mkdir()
    _room(full=False).export(twin)
    write_twin_json(twin, rec, sequences=[1])
    return rec, twin


def write_twin_json(twin, data, sequences, world_frame=None):
    """The TWIN.json simloc reconstruct writes beside a twin of `data` fused from `sequences`."""
    info = {"format": "simloc-twin", "mesh": twin.name, "world_frame": world_frame or world_frame_of(data),
            "source": {"data": str(data), "split": "train", "sequences": sequences},
            "camera": read_camera_json(data / "camera.json").to_json()}
    twin.with_suffix(".json").write_text(json.dumps(info))


def _frames(root, split="all"):
    return {ref.name: ref for ref in SevenScenesReader(root, split, load_color=False, load_depth=False).frames}


def _wall_mask(ref, rig):
    """(pixels of a recording frame whose ideal depth lands inside the twin's missing wall, pixels
    within a few centimetres of it, where rounding and pixel footprints make either outcome right)."""
    d = read_depth_png(ref.stem.with_name(ref.stem.name + ".depth.ideal.png"))
    v, u = np.mgrid[: d.shape[0], : d.shape[1]]
    K = rig.depth
    pts = np.stack([(u - K.cx) / K.fx * d, (v - K.cy) / K.fy * d, d, np.ones_like(d)], -1)
    x, y, z = np.moveaxis((pts @ read_pose(ref.pose_path).T)[..., :3], -1, 0)
    inside = (d > 0) & (x > WALL_X - 0.01) & (np.abs(y) < 1.46) & (z > 0.04) & (z < 2.36)
    near = (d > 0) & (x > WALL_X - 0.05)
    return inside, near


def test_condition_grammar_round_trips():
    texts = ["real", "ideal", "kinect_v1@2", "kinect_v1@1:shadows=off,grazing=off,near", "stereo", "blur11",
             "twin:ideal", "twin:kinect_v1", "twin:kinect_v1@2", "twin:kinect_v1@0.5:shadows=off,near",
             "twin:stereo"]
    for t in texts:
        c = parse_condition(t)
        assert c.text == t and c.label == t
        again = parse_condition(c.text)
        assert again == c
    assert parse_condition("twin:kinect_v1@2").source == "twin" and parse_condition("real").source == "real"
    assert parse_condition("kinect_v1@2").source == "ideal"
    assert split_conditions(",".join(texts)) == texts
    assert split_conditions("real,twin:kinect_v1@0,1,2,twin:ideal") == [
        "real", "twin:kinect_v1@0", "twin:kinect_v1@1", "twin:kinect_v1@2", "twin:ideal"]
    assert split_conditions(DEFAULT_DEPTH) == [parse_condition(c).text for c in split_conditions(DEFAULT_DEPTH)]
    # the profile condition keeps the study's one grammar, with or without twin:
    prof = "docs/real/kinect_v1_redkitchen.json"
    for t in (f"kinect_v1:profile={prof}", f"twin:kinect_v1:profile={prof}"):
        assert parse_condition(t).profile == prof and parse_condition(t).text == t
    assert parse_condition(f"twin:kinect_v1@profile={prof}").text == f"twin:kinect_v1:profile={prof}"
    assert short_label(f"twin:kinect_v1:profile={prof}") == "twin:kinect_v1:profile=kinect_v1_redkitchen.json"
    long = "twin:kinect_v1@1:shadows=off,profile=/a/b.json"
    assert short_label(long) == "twin:kinect_v1@1:shadows=off,profile=b.json"
    assert dose_of("twin:kinect_v1@2") == ("twin:kinect_v1", 2.0) and dose_of("twin:kinect_v1") is None
    for bad, msg in (("twin:sonar", "unknown sensor 'sonar'"), ("twin:", "expected twin:SENSOR"),
                     ("twin:real", "expected twin:SENSOR"), ("twin:twin:ideal", "expected twin:SENSOR"),
                     ("twin:stereo@2", "stereo takes no")):
        with pytest.raises(StudyError, match=msg):
            parse_condition(bad)
    assert "'twin:sonar'" in str(pytest.raises(StudyError, parse_condition, "twin:sonar").value)


def test_twin_depth_at_the_recorded_poses_with_real_colour_and_poses(recording, tmp_path):
    rec, twin = recording
    datasets = tmp_path / "datasets"
    ds = make_condition_dataset(rec, parse_condition("twin:ideal"), datasets / "twin_ideal", 1, twin)
    noisy = make_condition_dataset(rec, parse_condition("twin:kinect_v1@2"), datasets / "twin_kinect_v1@2", 1, twin)
    real, mine = _frames(rec), _frames(ds)
    assert sorted(mine) == sorted(real) and sorted(_frames(noisy)) == sorted(real)  # the same frame names
    assert sorted(_frames(ds, "test")) == sorted(_frames(rec, "test"))  # the test split is the recording's
    for name in ("TrainSplit.txt", "TestSplit.txt", "camera.json"):
        assert (ds / name).read_bytes() == (rec / name).read_bytes()
    rig = read_camera_json(rec / "camera.json")
    assert not rig.registered  # the 7-Scenes rig: the twin must be drawn in the depth camera
    inside_px = near_px = all_px = 0
    test = set(_frames(rec, "test"))
    for name, ref in real.items():
        got = mine[name]
        for a, b in ((ref.color_path, got.color_path), (ref.pose_path, got.pose_path)):
            assert a.name == b.name and a.read_bytes() == b.read_bytes()  # untouched: the recording's bytes
            assert a.stat().st_ino == b.stat().st_ino  # hard links, not copies
        ideal = read_depth_png(ref.stem.with_name(ref.stem.name + ".depth.ideal.png"))
        expect = np.where((ideal >= 0.8) & (ideal <= 4.0), ideal, 0)  # what the ideal sensor keeps
        d = read_depth_png(got.depth_path)
        wall, near = _wall_mask(ref, rig)
        edge = (np.abs(ideal - 0.8) <= 0.001) | (np.abs(ideal - 4.0) <= 0.001)  # a range limit within rounding
        seen = ~near & ~edge
        assert np.abs(d[seen] - expect[seen]).max() <= 0.0015  # equal within the millimetre quantisation
        assert np.all(d[wall] == 0)  # no twin surface: a hole
        dn = read_depth_png(noisy.joinpath(name + ".depth.png"))
        assert np.all(dn[wall] == 0)
        if name in test:
            inside_px, near_px, all_px = inside_px + wall.sum(), near_px + near.sum(), all_px + wall.size
        assert not np.array_equal(read_depth_png(ref.depth_path), d)  # not the recording's own (Kinect) depth
    m = json.loads((ds / "manifest.json").read_text())
    assert m["world_frame"] == world_frame_of(rec) and m["complete"]
    share = m["counterfactual"]["twin_no_surface_share"]["test"]
    assert inside_px > 0 and inside_px / all_px <= share <= near_px / all_px  # the missing wall's share
    # the noisy condition is the ideal one through the Kinect model: noise where the twin has depth
    both = [(read_depth_png(mine[n].depth_path), read_depth_png(noisy / f"{n}.depth.png")) for n in real]
    diff = np.concatenate([(a - b)[(a > 0) & (b > 0)] for a, b in both])
    assert 0.001 < np.std(diff) < 0.1
    # real: the recording as it is
    assert make_condition_dataset(rec, parse_condition("real"), datasets / "real", 1, twin) == rec


def test_a_profile_whose_holes_follow_the_colour_runs_as_a_twin_condition(recording, tmp_path):
    """kinect_v1's appearance term reads the colour of the depth camera's view. The recording's rig
    is not registered, so the twin is drawn with its colour in the depth camera (the same depth as in
    the recording's rig), and a calibrated profile with the term is a condition like any other."""
    rec, twin = recording
    profile = tmp_path / "appearance.json"
    profile.write_text(json.dumps({"format": "simloc-sensor-profile/1", "sensor": "kinect_v1",
                                   "params": {"hole_features": ["dark", "depth"], "hole_coef": [-1.0, 1.2, 0.3]}}))
    datasets = tmp_path / "datasets"
    plain = make_condition_dataset(rec, parse_condition("twin:kinect_v1"), datasets / "plain", 1, twin)
    ds = make_condition_dataset(rec, parse_condition(f"twin:kinect_v1:profile={profile}"), datasets / "app", 1, twin)
    render = json.loads((datasets / "_twin-render-ideal-registered" / "camera.json").read_text())
    assert render["registered"] and render["depth"] == read_camera_json(rec / "camera.json").to_json()["depth"]
    names = sorted(_frames(rec))
    holes = [(read_depth_png(ds / f"{n}.depth.png") == 0).mean()
             - (read_depth_png(plain / f"{n}.depth.png") == 0).mean() for n in names]
    assert min(holes) >= 0 and np.mean(holes) > 0.01  # the term adds holes to the same draw
    for n, ref in _frames(rec).items():  # the colour is still the recording's own
        assert (ds / f"{n}.color.png").read_bytes() == ref.color_path.read_bytes()


def test_a_twin_of_another_world_or_of_the_test_frames_is_refused(recording, tmp_path):
    rec, twin = recording
    read_twin(twin, rec)  # the good one passes
    other = tmp_path / "other.ply"
    other.write_bytes(twin.read_bytes())
    write_twin_json(other, rec, [1], world_frame="folder:elsewhere")
    with pytest.raises(TwinConditionError, match="world frame 'folder:elsewhere'"):
        read_twin(other, rec)
    write_twin_json(other, rec, [1, 2])
    with pytest.raises(TwinConditionError, match=r"fused from sequence\(s\) \[2\]"):
        read_twin(other, rec)
    other.with_suffix(".json").unlink()
    with pytest.raises(TwinConditionError, match="not a digital twin"):
        read_twin(other, rec)
    other.write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(TwinConditionError, match="not a readable triangle mesh"):
        read_twin(other, rec)


def test_study_on_a_recording_with_its_twin(recording, tmp_path):
    rec, twin = recording
    out = tmp_path / "study"
    args = ["study", "--data", str(rec), "--twin", str(twin), "--models", "pointnet_pose", "--depth",
            "real,twin:ideal", "--refine", "icp", "--out", str(out), "--degrade-workers", "1", *TINY]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(args) == 0
    rows = {r["depth"]: r for r in csv.DictReader(open(out / "results.csv"))}
    assert set(rows) == {"real", "twin:ideal"}
    assert rows["real"]["twin_no_surface"] == "" and 0 < float(rows["twin:ideal"]["twin_no_surface"]) < 1
    n_test = len(_frames(rec, "test"))
    assert all(int(r["frames_test"]) == n_test for r in rows.values())
    study = json.loads((out / "study.json").read_text())
    assert study["twin"] == str(twin.resolve()) and study["reference"] == "twin:ideal"
    summary = json.loads((out / "results.json").read_text())
    cell = next(c for c in summary["cells"] if c["depth"] == "real")
    assert "minus_reference" in cell["metrics"]["median_translation_m"]
    md = (out / "results.md").read_text()
    assert "twin: no surface" in md and "Difference to `twin:ideal`" in md
    # ICP aligned every condition to the twin, not to a map of the condition's frames
    assert not list((out / "datasets").glob("*.icp_map.ply"))
    ev = json.loads((out / "runs" / "real" / "pointnet_pose" / "seed0" / "eval_test_icp" / "metrics.json").read_text())
    assert "refined_within_5cm_5deg" in ev
    # the test frames the model was evaluated on are the recording's
    pred = out / "runs" / "twin_ideal" / "pointnet_pose" / "seed0" / "eval_test" / "predictions.csv"
    names = {r["frame"] for r in csv.DictReader(open(pred))}
    assert names == {ref.name for ref in list_sequence_frames(rec / "seq-02", 2)}
