"""Every command that writes an output folder takes its lock for the whole run (issue 12, item 1):
while another process holds it, train, protocol, study and reconstruct refuse with one line that
names the folder and the holder, and write nothing."""

from __future__ import annotations

import errno

import pytest

from fusionloc.commands.cli import main as fusionloc_main
from fusionloc.data.testing import write_box_dataset
from simloc.commands.cli import main as simloc_main
from simloc.format.lock import acquire


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_box_dataset(tmp_path_factory.mktemp("lk") / "box", frames=8, seed=3)


def _refused(capsys, rc, folder):
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert str(folder) in err[0] and "is being written by pid" in err[0], err[0]


@pytest.mark.parametrize("command", [
    ["train", "--model", "pointnet_pose", "--epochs", "1"],
    ["protocol", "--models", "pointnet_pose", "--epochs", "1"],
    ["study", "--models", "pointnet_pose", "--depth", "ideal", "--epochs", "1"],
])
def test_fusionloc_writers_refuse_a_locked_folder(scene, tmp_path, capsys, command):
    out = tmp_path / "out"
    data = ["--root" if command[0] == "protocol" else "--data", str(scene)]
    with acquire(out, "another job"):
        rc = fusionloc_main([*command, *data, "--out", str(out), "--workers", "0", "--no-progress",
                             "--pretrained", "none", "--points", "64", "--point-net", "small"])
        assert sorted(p.name for p in out.iterdir()) == [".simloc.lock"]
    _refused(capsys, rc, out)


def test_reconstruct_refuses_a_mesh_being_written(scene, tmp_path, capsys):
    out = tmp_path / "twin" / "box.ply"
    with acquire(out.parent, "another reconstruct", name=".simloc-box.ply.lock"):
        rc = simloc_main(["reconstruct", "--data", str(scene), "--out", str(out), "--no-progress"])
        assert not out.exists()
    _refused(capsys, rc, out.parent)


# ---- issue 23: shards, cells and studies that must not mix

STUDY = ["study", "--models", "pointnet_pose", "--depth", "ideal", "--epochs", "1", "--workers", "0", "--no-progress",
         "--pretrained", "none", "--points", "64", "--point-net", "small"]


def test_a_shard_runs_once_at_a_time(scene, tmp_path, capsys):
    """Two identical `--shard 1/1` jobs: the second is refused (it would train the same cells again)."""
    out = tmp_path / "st"
    with acquire(out, "fusionloc study --out", shared=True), \
            acquire(out, "fusionloc study --shard 1/1", name=".simloc.shard-1-of-1.lock"):
        rc = fusionloc_main([*STUDY, "--data", str(scene), "--shard", "1/1", "--out", str(out)])
        assert sorted(p.name for p in out.iterdir()) == [".simloc.lock", ".simloc.shard-1-of-1.lock"]
    _refused(capsys, rc, out)


def test_an_unsharded_study_waits_for_no_shard(scene, tmp_path, capsys):
    """While a shard of a study runs (its shared lock held), the unsharded study is refused."""
    out = tmp_path / "st"
    with acquire(out, "fusionloc study --out", shared=True), \
            acquire(out, "fusionloc study --shard 1/2", name=".simloc.shard-1-of-2.lock"):
        rc = fusionloc_main([*STUDY, "--data", str(scene), "--out", str(out)])
    _refused(capsys, rc, out)
    assert not out.exists()


@pytest.fixture(scope="module")
def simds(tmp_path_factory):
    """A tiny simloc render (a study degrades its ideal depth)."""
    out = tmp_path_factory.mktemp("sim") / "room"
    assert simloc_main(["render", "--scene", "room", "--frames", "8", "--sequences", "2", "--test-sequences", "1",
                        "--width", "32", "--height", "24", "--sensor", "ideal", "--workers", "1", "--no-progress",
                        "--out", str(out)]) == 0
    return out


def test_a_cell_claimed_by_another_process_is_left_to_it(simds, tmp_path, capsys):
    """A cell is run by one process: a study finds it claimed, says so, and leaves it; the
    datasets it made keep no lock file behind."""
    out = tmp_path / "st"
    cell = out / "runs" / "ideal" / "pointnet_pose" / "seed0"
    with acquire(cell, "another study"):
        rc = fusionloc_main([*STUDY, "--data", str(simds), "--seeds", "2", "--shard", "1/2", "--out", str(out)])
        assert sorted(p.name for p in cell.iterdir()) == [".simloc.lock"]
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "runs/ideal/pointnet_pose/seed0: skipped, is being written by pid" in err
    assert not list((out / "datasets").glob(".*.lock")), list((out / "datasets").iterdir())
    assert not (out / "datasets" / "ideal").exists()  # the source is rendered ideal: it is the condition's data


def test_a_read_only_output_is_named_not_its_lock_file(scene, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ro"
    out.mkdir()

    def denied(path, *a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr("simloc.format.lock.os.open", denied)
    rc = fusionloc_main(["train", "--model", "pointnet_pose", "--data", str(scene), "--out", str(out), "--workers", "0",
                         "--no-progress", "--pretrained", "none", "--points", "64", "--point-net", "small"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert f"{out}: not writable (Permission denied)" in err[0] and ".simloc.lock" not in err[0], err[0]
