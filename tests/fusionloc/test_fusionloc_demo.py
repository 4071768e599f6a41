"""`fusionloc demo`'s recipe without rendering: Kinect-like depth (the default sensor),
best.pt selected on a held-out sequence, theta in the point stream, and a dataset rendered
with another sensor refused rather than reused."""

from __future__ import annotations

import json
import subprocess

import pytest

from fusionloc.commands.cli import build_parser
from fusionloc.errors import FusionlocError
from fusionloc.experiments import demo
from fusionloc.experiments.demo import DemoConfig, demo_train_config, render_room


def test_demo_renders_kinect_like_depth(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(subprocess, "run", lambda cmd, **k: calls.append(cmd)
                        or subprocess.CompletedProcess(cmd, 0, "", ""))
    render_room(DemoConfig(), tmp_path / "room")
    cmd = calls[0]
    assert cmd[cmd.index("--sensor") + 1] == "kinect_v1"


def test_demo_refuses_a_dataset_of_another_sensor(tmp_path):
    data = tmp_path / "room"
    data.mkdir()
    (data / "TestSplit.txt").write_text("sequence4\n")
    (data / "manifest.json").write_text(json.dumps({"sensor": {"name": "ideal", "params": {}}}))
    with pytest.raises(FusionlocError, match="rendered with sensor 'ideal', not 'kinect_v1'"):
        render_room(DemoConfig(), data)
    render_room(DemoConfig(sensor="ideal"), data)  # the same sensor: reused, not rendered


def test_demo_selects_on_heldout_frames_with_theta():
    a = build_parser().parse_args(["demo"])
    assert (a.val_split, a.sensor) == ("heldout", "kinect_v1")
    cfg = demo_train_config(DemoConfig(val_split=a.val_split))
    assert cfg.val_split == "heldout" and cfg.model_config.theta_dim == 512
    assert demo_train_config(DemoConfig(val_split="test")).val_split == "test"
    assert demo.DemoConfig().sensor == "kinect_v1"
