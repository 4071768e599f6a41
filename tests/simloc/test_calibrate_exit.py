"""`simloc calibrate` exits 1 when the model's quantisation step is off the real one, and 0 when it
matches, on the TUM RGB-D frame committed under tests/data (CC BY 4.0)."""

import json

import simloc.sensors.kinect_v1 as kinect_v1
from simloc.commands.cli import main
from tests.conftest import ROOT

TUM = ROOT / "tests" / "data" / "tum-kinect-v1"


def test_calibrate_passes_with_the_model_and_fails_with_a_doubled_step(tmp_path, monkeypatch, capsys):
    ok = main(["calibrate", str(TUM), "--figure", str(tmp_path / "ok.png"), "--json", str(tmp_path / "ok.json")])
    assert ok == 0, capsys.readouterr().out
    good = json.loads((tmp_path / "ok.json").read_text())["step_relative_error"]
    real = kinect_v1.KinectV1Params

    def coarse(**kw):  # a quantiser of 1/4 px instead of 1/8: every depth step twice as large
        return real(**{**kw, "subpixel": 4})

    monkeypatch.setattr(kinect_v1, "KinectV1Params", coarse)
    bad = main(["calibrate", str(TUM), "--figure", str(tmp_path / "bad.png"), "--json", str(tmp_path / "bad.json")])
    out = capsys.readouterr().out
    assert bad == 1, out
    errs = json.loads((tmp_path / "bad.json").read_text())["step_relative_error"]
    worst = max(abs(e) for per in errs.values() for e in per.values())
    assert worst > 0.5 > 0.15 >= max(abs(e) for per in good.values() for e in per.values())
