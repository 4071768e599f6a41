"""Sensor profiles (issue 19 §1): read back what was written, refuse a malformed one in one line that
names the file and the field, and drive `simloc degrade`, `simloc render` and a study condition."""

from __future__ import annotations

import json

import pytest

from fusionloc.experiments.study import StudyError, parse_condition
from simloc.commands.cli import main
from simloc.sensors.profile import PROFILE_FORMAT, ProfileError, profile_params, read_profile, write_profile
from simloc.sensors.spec import format_sensor_spec, parse_sensor_spec
from tests.simloc.test_degrade import depth_bytes, make_dataset

FITTED = {"noise_gain_depths": [1.0, 3.0], "noise_gain": [1.5, 2.0], "distortion_sd": 0.001,
          "distortion_length_px": 30.0, "dropout_depths": [2.0], "dropout_rate": [0.05],
          "edge_jump_px": 4.0, "off": ["shadows"], "hole_features": ["dark", "depth"],
          "hole_coef": [-2.0, 1.0, 0.3], "hole_noise": 0.5, "hole_cell_px": 6}


def _write(path, obj) -> str:
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return str(path)


def test_profile_round_trip(tmp_path):
    path = tmp_path / "p.json"
    write_profile(path, "kinect_v1", FITTED, {"recording": "x"}, {"goals": {}})
    name, params = read_profile(path)
    assert name == "kinect_v1" and params == FITTED
    merged = profile_params(path, "kinect_v1", {"noise_scale": 2.0, "off": ["grazing"]})
    assert merged["noise_scale"] == 2.0 and merged["edge_jump_px"] == 4.0
    assert merged["off"] == ["shadows", "grazing"]  # switches add up


GOOD = {"format": PROFILE_FORMAT, "sensor": "kinect_v1", "params": FITTED}
BAD = [
    ("missing", None, "not found"),
    ("not json", "{nope", "not JSON"),
    ("a list", [1, 2], "JSON object"),
    ("old format", {**GOOD, "format": "v0"}, "field format"),
    ("unknown sensor", {**GOOD, "sensor": "kinect_v9"}, "field sensor"),
    ("params not an object", {**GOOD, "params": [1]}, "field params"),
    ("unknown parameter", {**GOOD, "params": {"noise_scael": 1}}, "field params.noise_scael"),
    ("NaN value", {**GOOD, "params": {"distortion_sd": float("nan")}}, "field params.distortion_sd"),
    ("object value", {**GOOD, "params": {"distortion_sd": {"a": 1}}}, "field params.distortion_sd"),
    ("rejected value", {**GOOD, "params": {"noise_gain_depths": [1.0, 2.0], "noise_gain": [1.0]}},
     "field params"),
    ("hole_coef of the wrong length", {**GOOD, "params": {"hole_features": ["dark"], "hole_coef": [1.0]}},
     "needs 2 numbers"),
    ("unknown hole feature", {**GOOD, "params": {"hole_features": ["shiny"], "hole_coef": [1.0, 1.0]}},
     "hole_features"),
    ("hole_features not names", {**GOOD, "params": {"hole_features": [1, 2], "hole_coef": [0.0, 1.0, 1.0]}},
     "hole_features"),
    ("hole_noise above 1", {**GOOD, "params": {"hole_noise": 2.0}}, "hole_noise"),
    ("NaN hole_coef", {**GOOD, "params": {"hole_features": ["dark"], "hole_coef": [1.0, float("nan")]}},
     "field params.hole_coef"),
]


@pytest.mark.parametrize("case, content, words", BAD, ids=[b[0] for b in BAD])
def test_malformed_profiles_are_one_clear_error(tmp_path, case, content, words):
    path = tmp_path / "p.json"
    if content is not None:
        _write(path, content)
    with pytest.raises(ProfileError) as e:
        read_profile(path)
    msg = str(e.value)
    assert str(path) in msg and words in msg and "\n" not in msg


def test_profile_of_another_sensor_is_refused(tmp_path):
    path = _write(tmp_path / "p.json", GOOD)
    with pytest.raises(ProfileError, match="--sensor stereo"):
        read_profile(path, "stereo")


def test_degrade_with_a_profile_equals_its_params_given_one_by_one(tmp_path):
    src = make_dataset(tmp_path / "in", seqs=(1,), frames=3)
    profile = _write(tmp_path / "p.json", GOOD)
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "a"), "--workers", "1",
                 "--sensor-profile", profile]) == 0
    one_by_one = []
    for k, v in FITTED.items():
        if k != "off":
            one_by_one += ["--sensor-param", f"{k}={json.dumps(v)}"]
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "b"), "--workers", "1",
                 *one_by_one, "--off", "shadows"]) == 0
    assert main(["degrade", "--in", str(src), "--out", str(tmp_path / "c"), "--workers", "1"]) == 0
    a, b, c = (depth_bytes(tmp_path / n, seqs=(1,), frames=3) for n in "abc")
    assert a == b and a != c
    params = json.loads((tmp_path / "a" / "manifest.json").read_text())["sensor"]["params"]
    assert params["distortion_sd"] == 0.001 and params["noise_gain"] == [1.5, 2.0]


@pytest.mark.parametrize("command", ["degrade", "render"])
def test_commands_refuse_a_bad_profile_in_one_line(tmp_path, capsys, command):
    bad = _write(tmp_path / "bad.json", {**GOOD, "params": {"noise_scael": 1}})
    if command == "degrade":
        src = make_dataset(tmp_path / "in", seqs=(1,), frames=2)
        argv = ["degrade", "--in", str(src), "--out", str(tmp_path / "o"), "--sensor-profile", bad]
    else:
        argv = ["render", "--scene", "room", "--frames", "4", "--width", "80", "--height", "60",
                "--out", str(tmp_path / "o"), "--sensor-profile", bad]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.json" in err[0] and "params.noise_scael" in err[0]
    assert not (tmp_path / "o").exists()


def test_render_with_a_profile_records_its_params(tmp_path):
    profile = _write(tmp_path / "p.json", GOOD)
    out = tmp_path / "r"
    assert main(["render", "--scene", "room", "--frames", "2", "--sequences", "2", "--test-sequences", "1",
                 "--width", "80", "--height", "60", "--out", str(out), "--sensor-profile", profile,
                 "--sensor-param", "edge_jump_px=3", "--no-progress", "--workers", "1"]) == 0
    params = json.loads((out / "manifest.json").read_text())["sensor"]["params"]
    assert params["distortion_sd"] == 0.001 and params["dropout_rate"] == [0.05]
    assert params["edge_jump_px"] == 3  # --sensor-param goes on top of the profile
    assert "shadows" in params["off"]


def test_study_condition_names_a_profile(tmp_path):
    path = _write(tmp_path / "p.json", GOOD)
    for text in (f"kinect_v1:profile={path}", f"kinect_v1@profile={path}"):
        name, params = parse_sensor_spec(text)
        assert name == "kinect_v1" and params == {"profile": path}
        cond = parse_condition(text)
        assert cond.profile == path and cond.noise_scale is None
    assert parse_sensor_spec(format_sensor_spec("kinect_v1", {"noise_scale": 2.0, "profile": path})) == \
        ("kinect_v1", {"noise_scale": 2.0, "profile": path})
    with pytest.raises(StudyError, match="missing.json: sensor profile not found"):
        parse_condition(f"kinect_v1:profile={tmp_path / 'missing.json'}")
