"""Progress in a log reads like a log: plain lines, a bounded number of them, no carriage returns;
a terminal still gets tqdm's bar."""

import io
import math
import os
import subprocess
import sys

import pytest
from tqdm import tqdm

from simloc.format import progress as prog
from tests.conftest import ROOT


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class Tty(io.StringIO):
    def isatty(self):
        return True


def _lines(total, seconds_per_item, **kw):
    out, clock = io.StringIO(), Clock()
    bar = prog.LineProgress(total=total, desc="work", unit="frame", stream=out, clock=clock, **kw)
    for _ in range(total):
        clock.t += seconds_per_item
        bar.update()
    bar.close()
    return out.getvalue(), bar


@pytest.mark.parametrize("total, per_item", [(2000, 0.025), (7, 3.0), (100_000, 0.0001), (50, 10.0), (1, 0.1)])
def test_a_line_per_tenth_or_half_minute_and_one_at_the_end(total, per_item):
    text, bar = _lines(total, per_item)
    assert "\r" not in text and text.endswith("\n")
    lines = text.splitlines()
    duration = total * per_item
    # at most one line per tenth of the work, one per 30 s while it moves, and the closing one
    assert len(lines) <= 10 + math.floor(duration / prog.EVERY_S) + 1
    assert lines[-1].startswith(f"work: {total}/{total} frames (100 %)") and lines[-1].endswith("done")
    # and never silent for longer than 30 s (plus one item) while the work moves
    if duration >= 2 * prog.EVERY_S:
        assert len(lines) >= duration / (prog.EVERY_S + per_item)


def test_the_tenths_are_reported_in_order_with_rate_and_time_left():
    text, _ = _lines(1000, 0.05)  # 50 s of work: one line per tenth (each 5 s apart)
    lines = text.splitlines()
    percents = [int(line.split("(")[1].split(" %")[0]) for line in lines]
    assert percents == [10, 20, 30, 40, 50, 60, 70, 80, 90, 100]
    assert lines[-1].endswith("50 s elapsed, done")
    assert "20 frames/s" in lines[0] and "5 s elapsed" in lines[0] and "about 45 s left" in lines[0]


def test_a_resumed_job_counts_from_where_it_was():
    out, clock = io.StringIO(), Clock()
    bar = prog.LineProgress(total=100, initial=60, desc="degrade", unit="frame", stream=out, clock=clock)
    for _ in range(40):
        clock.t += 1.0
        bar.update()
    bar.close()
    lines = out.getvalue().splitlines()
    assert [line.split(" (")[1].split(" %")[0] for line in lines] == ["70", "80", "90", "100"]
    assert "1 frames/s" in lines[0]  # the rate counts this run's frames, not the skipped ones


def test_unknown_totals_print_by_time_only_and_inner_loops_leave_no_closing_line():
    out, clock = io.StringIO(), Clock()
    bar = prog.LineProgress(iter(range(300)), desc="icp", unit="frame", stream=out, clock=clock, leave=False)
    for _ in bar:
        clock.t += 1.0
    lines = out.getvalue().splitlines()
    assert len(lines) == 300 // prog.EVERY_S  # every 30 s, and no closing line (leave=False)
    assert lines[0].startswith("icp: 30 frames, 1 frames/s")


def test_postfix_is_part_of_the_line():
    out, clock = io.StringIO(), Clock()
    bar = prog.LineProgress(total=2, desc="pointnet epoch 1/3", unit="batch", stream=out, clock=clock)
    bar.set_postfix({"loss": "0.123"})
    clock.t = 5.0
    bar.update(2)
    bar.close()
    assert out.getvalue().splitlines()[0].endswith("(loss=0.123)")


def test_the_mode_follows_the_stream_and_the_environment(monkeypatch):
    monkeypatch.delenv(prog.MODE_ENV, raising=False)
    assert prog.progress_mode(io.StringIO()) == "lines"
    assert prog.progress_mode(Tty()) == "bar"
    assert isinstance(prog.progress(total=3, stream=Tty()), tqdm)
    assert isinstance(prog.progress(total=3, stream=io.StringIO()), prog.LineProgress)
    for mode in ("bar", "lines", "off"):
        monkeypatch.setenv(prog.MODE_ENV, mode)
        assert prog.progress_mode(Tty()) == prog.progress_mode(io.StringIO()) == mode
    monkeypatch.setenv(prog.MODE_ENV, "fancy")
    with pytest.raises(ValueError, match="SIMLOC_PROGRESS='fancy': expected one of auto, bar, lines, off"):
        prog.progress_mode(io.StringIO())


def test_disabled_or_off_prints_nothing_but_still_iterates(monkeypatch):
    out = io.StringIO()
    monkeypatch.setenv(prog.MODE_ENV, "auto")
    assert list(prog.progress(range(5), disable=True, stream=out)) == [0, 1, 2, 3, 4]
    monkeypatch.setenv(prog.MODE_ENV, "off")
    bar = prog.progress(total=5, stream=Tty())
    bar.update(5)
    bar.close()
    assert out.getvalue() == "" and bar.n == 5


def test_a_render_logged_to_a_pipe_writes_plain_lines(tmp_path):
    """The command itself, stderr to a pipe (as in CI or `> log 2>&1`): no carriage return,
    a bounded number of lines, and the closing one."""
    env = {k: v for k, v in os.environ.items() if k != prog.MODE_ENV}
    args = ["render", "--scene", "room", "--frames", 30, "--sequences", 2, "--test-sequences", 1,
            "--width", 32, "--height", 24, "--sensor", "ideal", "--workers", 1, "--out", tmp_path / "r"]
    p = subprocess.run([sys.executable, "-m", "simloc", *map(str, args)], cwd=ROOT, env=env, capture_output=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    err = p.stderr.decode()
    assert "\r" not in err and "\x1b[" not in err
    lines = [line for line in err.splitlines() if line.startswith("render room:")]
    assert 1 <= len(lines) <= 12, err
    assert lines[-1].startswith("render room: 30/30 frames (100 %)") and lines[-1].endswith("done")


def test_reconstruct_logged_to_a_pipe_writes_plain_lines(small_dataset, tmp_path):
    """The issue's example: `simloc reconstruct` into a log wrote hundreds of '\\r' updates."""
    from tests.conftest import run_cli

    env = {k: v for k, v in os.environ.items() if k != prog.MODE_ENV}
    p = run_cli("reconstruct", "--data", small_dataset, "--out", tmp_path / "room.ply", "--voxel-size", 0.04,
                "--trunc", 0.12, env=env)
    assert "\r" not in p.stderr
    lines = [line for line in p.stderr.splitlines() if line.startswith(f"reconstruct {small_dataset.name}:")]
    assert 1 <= len(lines) <= 12, p.stderr
    assert lines[-1].endswith("done")


def test_a_bad_mode_is_one_line_and_exit_2(tmp_path):
    from tests.conftest import run_cli

    p = run_cli("render", "--scene", "room", "--frames", 4, "--sequences", 2, "--test-sequences", 1,
                "--width", 32, "--height", 24, "--out", tmp_path / "r", env={prog.MODE_ENV: "fancy"}, check=False)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines() == [
        "simloc render: error: SIMLOC_PROGRESS='fancy': expected one of auto, bar, lines, off"]
    assert not (tmp_path / "r").exists()  # refused before anything was written
