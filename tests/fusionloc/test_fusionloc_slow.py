"""Slow tests (make test-slow): the models learn on rendered data, and training runs under
torchrun with two CPU processes (gloo)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from fusionloc.commands.cli import main
from fusionloc.data.testing import write_box_dataset

ROOT = Path(__file__).resolve().parents[2]
CPU = ["--backbone", "resnet18", "--pretrained", "none", "--feat-dim", "512", "--fusion-dim",
       "512", "--point-net", "small", "--points", "512", "--image-size", "64", "--batch-size",
       "32", "--lr", "1e-3", "--workers", "1", "--cache", "--no-progress"]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """The room rendered by simloc in a child process (this process holds torch). Four
    sequences of 800 frames: each walks the whole tour, the last one is the test one."""
    out = tmp_path_factory.mktemp("render") / "room"
    cmd = [sys.executable, "-m", "simloc", "render", "--scene", "room", "--frames", "3200",
           "--out", str(out), "--sequences", "4", "--test-sequences", "1", "--width", "160",
           "--height", "120", "--sensor", "ideal", "--seed", "0", "--workers", "0",
           "--no-progress"]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert p.returncode == 0, p.stderr
    return out


@pytest.mark.slow
@pytest.mark.parametrize("model,epochs", [("pointnet_pose", 30), ("fusionloc", 16)])
def test_models_learn_on_rendered_data(rendered, tmp_path, model, epochs):
    run = tmp_path / model
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["train", "--data", str(rendered), "--model", model, "--epochs", str(epochs),
                     "--max-train-frames", "600", "--max-val-frames", "200", "--val-every",
                     "4", "--out", str(run), *CPU]) == 0
        assert main(["eval", "--data", str(rendered), "--checkpoint", str(run / "best.pt"),
                     "--max-frames", "400", "--workers", "1", "--no-progress"]) == 0
    m = json.loads((run / "eval_test" / "metrics.json").read_text())
    baseline = m["baseline_mean_position_median_translation_m"]
    assert baseline > 0.5
    assert m["median_translation_m"] < 0.5 * baseline, (m["median_translation_m"], baseline)


@pytest.mark.slow
def test_torchrun_two_cpu_processes(tmp_path):
    scene = write_box_dataset(tmp_path / "box", frames=16, seed=4)
    run = tmp_path / "ddp"
    tiny = ["--backbone", "resnet18", "--pretrained", "none", "--feat-dim", "32",
            "--fusion-dim", "32", "--point-net", "small", "--points", "128", "--image-size",
            "32", "--batch-size", "4", "--workers", "0", "--no-progress"]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
           "2", "-m", "fusionloc", "train", "--data", str(scene), "--model", "fusionloc",
           "--epochs", "2", "--out", str(run), *tiny]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["world_size"] == 2
    rows = (run / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 3  # header + 2 epochs, written once (rank 0)
    from fusionloc.models.checkpoint import load_checkpoint

    ck = load_checkpoint(run / "last.pt", expect_model="fusionloc")
    assert not any(k.startswith("module.") for k in ck["state_dict"])  # plain, not DDP-wrapped
    # 20 training frames (2 sequences of 16 less their spread held-out blocks and the gaps around
    # them), 2 processes -> 10 per process; batch 4 with the partial last batch dropped (10 >= 2 x 4)
    # -> 2 steps per epoch per process
    assert cfg["train_frames"] == 20
    assert ck["optimizer"]["state"][0]["step"].item() == 4


@pytest.mark.slow
def test_gpu_script_runs_on_the_cpu():
    """benchmarks/gpu.py without CUDA: its checks at a tiny size on the CPU, one table, and
    the loss-falls / eval-equals-predict / torchrun checks pass."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CUDA_VISIBLE_DEVICES": ""}
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "gpu.py"), "--device", "cpu"],
                       capture_output=True, text=True, cwd=ROOT, timeout=600, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    table = [line for line in p.stdout.splitlines() if line.startswith("| ")]
    assert table[0] == "| check | setting | result | status |"
    assert sum("PASS" in line for line in table) == 3 and "FAIL" not in p.stdout
    assert "CUDA parts (AMP with GradScaler, NCCL, GPU figures) are SKIPPED" in p.stdout
