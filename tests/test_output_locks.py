"""Every command that writes an output folder takes its lock for the whole run (issue 12, item 1):
while another process holds it, train, protocol, study and reconstruct refuse with one line that
names the folder and the holder, and write nothing."""

from __future__ import annotations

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
