"""Nothing lost, nothing mixed: one writer per output folder (shards of one job excepted), files
readable as an ordinary open() would make them, a run that wrote no frame leaves nothing behind,
and a full disk names the file."""

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import simloc.render.job as job
from simloc.commands.cli import _message, main
from simloc.errors import SimlocError
from simloc.format import atomic_write_bytes
from simloc.format.atomic import file_mode, link_or_copy
from simloc.format.lock import FolderLockedError, acquire
from tests.conftest import ROOT, SMALL, run_main
from tests.simloc.test_render_cli import file_bytes


def test_lock_refuses_a_second_writer_naming_the_holder(tmp_path):
    out = tmp_path / "d"
    with acquire(out, "simloc render"):
        with pytest.raises(FolderLockedError, match=rf"being written by pid {os.getpid()} \(simloc render"):
            with acquire(out, "simloc degrade"):
                pass
        # shards share the folder with each other, never with an exclusive writer
        with pytest.raises(FolderLockedError):
            with acquire(out, "simloc render", shared=True):
                pass
    with acquire(out, "simloc render", shared=True):
        with acquire(out, "simloc render", shared=True):
            with pytest.raises(FolderLockedError):
                with acquire(out, "simloc render"):
                    pass
    assert not out.exists()  # created by the lock, empty, so removed with it


def test_render_into_a_folder_another_process_writes_is_refused(tmp_path, capsys):
    out = tmp_path / "d"
    with acquire(out, "simloc render"):
        rc = main(["render", *map(str, SMALL), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and f"pid {os.getpid()}" in err and "\n" not in err
    assert not out.exists()


def test_two_renders_started_together_one_wins_whole(tmp_path):
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "simloc", "render", *map(str, SMALL), "--out", str(out), "--workers", "1"]
    procs = [subprocess.Popen(cmd + ["--seed", str(s)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for s in (1, 2)]
    results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
    codes = sorted(rc for rc, _ in results)
    # either one was refused while the other wrote, or the second came after the first finished
    # and found the folder not empty; never two successes into one folder
    assert codes == [0, 2], results
    loser = next(err for rc, err in results if rc == 2)
    assert "being written by pid" in loser or "exists and is not empty" in loser
    seed = json.loads((out / "manifest.json").read_text())["seed"]
    ref = tmp_path / "ref"
    run_main("render", *SMALL, "--out", ref, "--workers", 1, "--seed", seed)
    assert file_bytes(out) == file_bytes(ref)


def test_shards_of_one_job_write_one_folder_at_the_same_time(small_ref, tmp_path):
    full = small_ref
    out = tmp_path / "shared"
    procs = [subprocess.Popen([sys.executable, "-m", "simloc", "render", *map(str, SMALL), "--out", str(out),
                               "--workers", "1", "--shard", f"{i}/2"], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in (1, 2)]
    for p in procs:
        assert p.wait(timeout=600) == 0, p.stderr.read()
    assert file_bytes(out) == file_bytes(full)
    m = json.loads((out / "manifest.json").read_text())
    assert m["complete"] and m["rendered_sequences"] == [1, 2, 3]
    # a shard of another job (another seed) is refused, and so is a plain render over it
    p = run_main("render", *SMALL, "--out", out, "--shard", "1/2", "--seed", 9, check=False)
    assert p.returncode == 2 and "different settings" in p.stderr and "seed" in p.stderr


def test_files_get_the_mode_of_an_ordinary_open(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_bytes(tmp_path / "a.bin", b"x")
        with open(tmp_path / "b.bin", "wb") as f:
            f.write(b"x")
    finally:
        os.umask(old)
    mode = (tmp_path / "a.bin").stat().st_mode & 0o777
    assert mode == (tmp_path / "b.bin").stat().st_mode & 0o777 == file_mode()
    assert mode & 0o044  # group and others can read (0600 before)


def test_rendered_files_are_readable_by_others(small_dataset):
    for p in [small_dataset / "manifest.json", *sorted(small_dataset.glob("seq-01/frame-000000.*"))]:
        assert p.stat().st_mode & 0o777 == file_mode(), p


def test_a_render_that_wrote_no_frame_leaves_nothing(tmp_path, monkeypatch):
    def no_gl(*args):
        raise SimlocError("no headless OpenGL (test)")

    monkeypatch.setattr(job, "_worker_init", no_gl)
    out = tmp_path / "d"
    cfg = job.RenderConfig(scene="room", frames=12, sequences=3, test_sequences=1, width=32, height=24,
                           workers=1, out=str(out), progress=False)
    with pytest.raises(SimlocError, match="no headless OpenGL"):
        job.render_dataset(cfg)
    assert not out.exists()  # no manifest to make the corrected rerun need --force
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(SimlocError):
        job.render_dataset(job.RenderConfig(**{**cfg.__dict__, "force": True}))  # refused: not simloc's
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_full_disk_names_the_file(tmp_path, monkeypatch):
    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    target = tmp_path / "seq-01" / "frame-000000.depth.png"
    target.parent.mkdir()
    with pytest.raises(OSError) as e:
        atomic_write_bytes(target, b"data")
    assert _message(e.value) == f"{target}: No space left on device while writing"
    assert list(target.parent.iterdir()) == []  # no temporary file left


def test_locks_leave_no_file_behind(small_dataset):
    assert not list(Path(small_dataset).glob(".simloc*"))


def test_link_or_copy_replaces_the_target_with_a_link_that_outlives_an_atomic_replace_of_its_source(tmp_path):
    src, dst = tmp_path / "last.pt", tmp_path / "steps" / "last.pt"
    dst.parent.mkdir()
    dst.write_bytes(b"older")
    atomic_write_bytes(src, b"epoch 1")
    link_or_copy(src, dst)
    assert dst.read_bytes() == b"epoch 1" and dst.stat().st_ino == src.stat().st_ino
    atomic_write_bytes(src, b"epoch 2")  # training replaces its checkpoint: the link keeps epoch 1
    assert dst.read_bytes() == b"epoch 1"
    assert sorted(p.name for p in dst.parent.iterdir()) == ["last.pt"]  # no temporary left
