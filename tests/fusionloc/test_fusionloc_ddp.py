"""Two gloo processes on the CPU, each running the trainer as torchrun would start it
(tests/fusionloc/ddp_worker.py): no rank trains zero steps when its share is below the batch
size, MapNet's beta and gamma are averaged like the weights, validation is sharded and gives
every rank the whole set's errors, and an existing run folder stops every rank at once."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from fusionloc.data.testing import write_box_dataset

ROOT = Path(__file__).resolve().parents[2]
WORKER = Path(__file__).with_name("ddp_worker.py")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_two(scene: Path, jobs: list[Path], tmp: Path, timeout: float = 240) -> list[list[dict]]:
    """Two ranks that run every job (a run folder) in turn; per job, [rank 0's result, rank 1's]."""
    port = _free_port()
    procs = []
    for rank in (0, 1):
        env = {**os.environ, "RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": "2",
               "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "OMP_NUM_THREADS": "1",
               "PYTHONPATH": str(ROOT), "FUSIONLOC_DIST_TIMEOUT_S": "120"}
        args = [str(a) for k, out in enumerate(jobs) for a in (out, tmp / f"job{k}-rank{rank}.json")]
        procs.append(subprocess.Popen([sys.executable, str(WORKER), str(scene), *args],
                                      env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    for p in procs:
        try:
            _, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            pytest.fail("a rank hung")
        assert p.returncode == 0, err[-3000:]
    return [[json.loads((tmp / f"job{k}-rank{r}.json").read_text()) for r in (0, 1)] for k in range(len(jobs))]


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    # 2 training sequences of 7: 4 + 4 training frames after the held-out block and its gaps, so
    # each of 2 ranks holds 4 < batch size 8 (such a rank used to train 0 steps)
    return write_box_dataset(tmp_path_factory.mktemp("ddp") / "box", frames=7, seed=5)


@pytest.fixture(scope="module")
def ddp_runs(small_scene, tmp_path_factory):
    """One pair of ranks: first a run folder that already holds a run (refused), then a training."""
    tmp = tmp_path_factory.mktemp("ddp-runs")
    old = tmp / "old"
    old.mkdir()
    (old / "best.pt").write_bytes(b"x")
    refused, trained = _run_two(small_scene, [old, tmp / "run"], tmp)
    return {"refused": refused, "trained": trained, "run": tmp / "run"}


def test_ddp_ranks_train_agree_and_validate_sharded(ddp_runs):
    out = ddp_runs["run"]
    r0, r1 = ddp_runs["trained"]
    assert "error" not in r0 and "error" not in r1, (r0, r1)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["world_size"] == 2 and cfg["train_frames"] == 8 and cfg["val_frames"] == 2
    assert r0["samples_per_rank"] == r1["samples_per_rank"] == 4
    assert r0["steps"] == r1["steps"] == 2  # one step per epoch on each rank, not zero
    # the ranks saw different frames; averaged gradients keep one beta, gamma and weights
    assert r0["beta"] == pytest.approx(r1["beta"], abs=1e-7) and r0["beta"] != 0.0
    assert r0["gamma"] == pytest.approx(r1["gamma"], abs=1e-7) and r0["gamma"] != -3.0
    assert r0["weights"] == pytest.approx(r1["weights"], rel=1e-6)
    # sharded validation: each rank predicted one frame, both report the two-frame metrics
    assert r0["val_frames"] == r1["val_frames"] == 2 and r0["val_median"] == r1["val_median"]
    from fusionloc.models.checkpoint import load_checkpoint

    ck = load_checkpoint(out / "last.pt")
    assert ck["loss_state"]["beta"].item() == pytest.approx(r0["beta"], abs=1e-7)


def test_ddp_every_rank_refuses_a_folder_that_holds_a_run(ddp_runs):
    r0, r1 = ddp_runs["refused"]
    expected = "already holds a run (best.pt)"
    assert expected in r0.get("error", "") and expected in r1.get("error", ""), (r0, r1)


@pytest.mark.slow
def test_ddp_every_rank_refuses_a_file_as_run_folder(small_scene, tmp_path):
    out = tmp_path / "old"
    out.write_text("a file")
    [(r0, r1)] = _run_two(small_scene, [out], tmp_path, timeout=120)
    assert "is not a folder" in r0.get("error", "") and "is not a folder" in r1.get("error", ""), (r0, r1)
