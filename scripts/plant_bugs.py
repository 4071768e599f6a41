#!/usr/bin/env python3
"""Plant six plausible bugs, one at a time, in a scratch copy of the repository and report
which tests catch each (STYLE §15: a bug is caught twice, once end to end).

    python scripts/plant_bugs.py [--bug NAME ...] [--scratch DIR] [--json FILE] [--no-baseline]

The copy holds the files git tracks plus the untracked ones it does not ignore; the working
tree is never touched. For each bug the relevant tests run first on the clean copy (they must
pass, or the report says so) and then with the bug planted; a test that fails with the bug is
one that catches it. The report is a Markdown table on stdout (and JSON with --json).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROMISES = "tests/fusionloc/test_fusionloc_promises.py"
GEOMETRY = "tests/fusionloc/test_fusionloc_geometry.py"


@dataclass
class Bug:
    """One planted bug: `old` (which must occur exactly once in `path`) becomes `new`."""

    name: str
    what: str
    path: str
    old: str
    new: str
    tests: list[str]
    end_to_end: list[str] = field(default_factory=list)  # which of `tests` go through files/CLI
    note: str = ""


BUGS = [
    Bug("rotation-error-halved", "the rotation error is half the angle (arccos of the dot product, not twice it)",
        "fusionloc/evaluation/metrics.py",
        "return np.degrees(2.0 * np.arccos(d))", "return np.degrees(np.arccos(d))",
        [f"{GEOMETRY}::test_metrics", f"{PROMISES}::test_predictions_csv_errors_agree_with_metrics_json"],
        [f"{PROMISES}::test_predictions_csv_errors_agree_with_metrics_json"]),
    Bug("qlog-no-hemisphere", "the quaternion log without its hemisphere fix (q and -q differ)",
        "fusionloc/data/poses.py",
        "    q = np.where(q[..., :1] < 0, -q, q)\n", "",
        [f"{GEOMETRY}::test_qlog_qexp_round_trip_and_rotation_matrices",
         f"{PROMISES}::test_qlog_agrees_with_rotation_vectors_on_both_hemispheres",
         f"{PROMISES}::test_predictions_csv_errors_agree_with_metrics_json",
         f"{PROMISES}::test_pseudo_lidar_read_from_files_lands_on_the_walls"],
        [f"{PROMISES}::test_predictions_csv_errors_agree_with_metrics_json",
         f"{PROMISES}::test_pseudo_lidar_read_from_files_lands_on_the_walls"],
        note="no end-to-end test can see it: every quaternion the pipeline makes comes from "
             "simloc.geometry.rotation_to_quaternion, which already returns w >= 0, so the fix "
             "only guards library callers (caught by two property tests)"),
    Bug("mapnet-no-rotation-term", "the MapNet loss without its rotation term",
        "fusionloc/models/losses.py",
        "t_loss * torch.exp(-self.beta) + self.beta + q_loss * torch.exp(-self.gamma) + self.gamma",
        "t_loss * torch.exp(-self.beta) + self.beta",
        ["tests/fusionloc/test_fusionloc_models.py::test_mapnet_loss",
         "tests/fusionloc/test_fusionloc_models.py::test_loss_falls_on_one_batch",
         f"{PROMISES}::test_both_loss_weights_are_learnt"],
        [f"{PROMISES}::test_both_loss_weights_are_learnt"]),
    Bug("opengl-z-sign-dropped", "opencv_to_opengl flips y only (the z sign dropped)",
        "simloc/geometry.py",
        "_CV_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])", "_CV_FROM_GL = np.diag([1.0, -1.0, 1.0, 1.0])",
        ["tests/simloc/test_geometry.py", "tests/simloc/test_render_depth.py"],
        ["tests/simloc/test_render_depth.py"]),
    Bug("depth-in-millimetres", "the reader forgets the depth scale (depth PNG millimetres read as metres)",
        "fusionloc/data/reader.py",
        "depth = read_depth_png(ref.depth_path, scale=self.rig.depth_scale)",
        "depth = read_depth_png(ref.depth_path, scale=1.0)",
        ["tests/fusionloc/test_fusionloc_reader.py",
         f"{PROMISES}::test_pseudo_lidar_read_from_files_lands_on_the_walls"],
        [f"{PROMISES}::test_pseudo_lidar_read_from_files_lands_on_the_walls"]),
    Bug("principal-point-swapped", "back-projection with cx and cy swapped",
        "fusionloc/data/pointcloud.py",
        "K = torch.from_numpy(intr.matrix().astype(np.float32))[None]",
        "K = torch.from_numpy(PinholeIntrinsics(intr.fx, intr.fy, intr.cy, intr.cx).matrix()"
        ".astype(np.float32))[None]",
        [f"{GEOMETRY}::test_plane_backprojects_to_plane", f"{GEOMETRY}::test_box_room_depth_is_consistent_with_walls",
         f"{PROMISES}::test_pseudo_lidar_read_from_files_lands_on_the_walls"],
        [f"{PROMISES}::test_pseudo_lidar_read_from_files_lands_on_the_walls"]),
]


def copy_repo(dst: Path) -> None:
    """The files git tracks and the untracked ones it does not ignore, into dst."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


def run_tests(repo: Path, tests: list[str], tag: str) -> tuple[set[str], set[str], float]:
    """Run pytest on `tests` in `repo` (slow ones included); returns (failed, passed, seconds).
    Test ids are 'file::name' (parameters dropped: a test fails when any of its cases fails)."""
    xml = repo / f".plant-{tag}.xml"
    env = {**os.environ, "PYTHONPATH": str(repo), "PYTHONDONTWRITEBYTECODE": "1"}
    t0 = time.time()
    subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "slow or not slow",
                    f"--junitxml={xml}", *tests], cwd=repo, env=env, capture_output=True, text=True)
    seconds = time.time() - t0
    failed, passed = set(), set()
    if xml.is_file():
        for case in ET.parse(xml).getroot().iter("testcase"):
            path = case.get("file") or case.get("classname", "").replace(".", "/") + ".py"
            name = case.get("name", "").split("[")[0]
            tid = f"{path}::{name}"
            bad = case.find("failure") is not None or case.find("error") is not None
            (failed if bad else passed).add(tid)
        xml.unlink()
    return failed, passed - failed, seconds


def _covers(selector: str, tid: str) -> bool:
    return tid == selector or tid.startswith(selector + "::")


def plant(repo: Path, bug: Bug, baseline: bool) -> dict:
    target = repo / bug.path
    original = target.read_text()
    if original.count(bug.old) != 1:
        raise SystemExit(f"plant_bugs: {bug.name}: the text to replace occurs {original.count(bug.old)} "
                         f"times in {bug.path} (expected once); update the script")
    base_failed: set[str] = set()
    if baseline:
        base_failed, _, _ = run_tests(repo, bug.tests, f"{bug.name}-clean")
    target.write_text(original.replace(bug.old, bug.new))
    try:
        failed, passed, seconds = run_tests(repo, bug.tests, bug.name)
    finally:
        target.write_text(original)
    caught = sorted(failed - base_failed)
    e2e = sorted(t for t in caught if any(_covers(s, t) for s in bug.end_to_end))
    return {"bug": bug.name, "what": bug.what, "file": bug.path, "caught_by": caught,
            "caught_end_to_end": e2e, "passed_with_bug": sorted(passed),
            "failing_without_bug": sorted(base_failed), "seconds": round(seconds, 1), "note": bug.note,
            "selected": bug.tests}


def report_markdown(rows: list[dict]) -> str:
    lines = ["| bug | caught by (tests failing with it) | of them end to end | passed with the bug |",
             "|---|---|---|---|"]
    short = lambda t: t.replace("tests/", "").replace(".py::", "::")  # noqa: E731
    for r in rows:
        named = [t for t in r["passed_with_bug"] if t in r["selected"]]  # tests named one by one
        rest = len(r["passed_with_bug"]) - len(named)
        passed = [short(t) for t in named] + ([f"{rest} more of the files run"] if rest else [])
        lines.append(f"| `{r['bug']}`: {r['what']} | {len(r['caught_by'])}: "
                     + "<br>".join(short(t) for t in r["caught_by"])
                     + f" | {len(r['caught_end_to_end'])} | " + ("<br>".join(passed) or "-") + " |")
    notes = [f"- `{r['bug']}`: {r['note']}" for r in rows if r["note"]]
    broken = [f"- `{r['bug']}`: failing before the bug was planted: {', '.join(r['failing_without_bug'])}"
              for r in rows if r["failing_without_bug"]]
    return "\n".join(lines + ([""] + notes if notes else []) + ([""] + broken if broken else [])) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bug", action="append", choices=[b.name for b in BUGS],
                   help="plant only this bug (repeatable; default: all six)")
    p.add_argument("--scratch", default=None, help="folder for the copy (default: a temporary one, removed)")
    p.add_argument("--json", default=None, help="also write the report as JSON to this file")
    p.add_argument("--no-baseline", action="store_true", help="skip the clean runs (faster)")
    a = p.parse_args(argv)
    bugs = [b for b in BUGS if not a.bug or b.name in a.bug]
    scratch = Path(a.scratch) if a.scratch else Path(tempfile.mkdtemp(prefix="plant-bugs-"))
    if a.scratch and scratch.exists() and any(scratch.iterdir()):
        raise SystemExit(f"plant_bugs: --scratch {scratch}: not empty")
    scratch.mkdir(parents=True, exist_ok=True)
    try:
        copy_repo(scratch)
        rows = []
        for bug in bugs:
            print(f"planting {bug.name} in {bug.path} ...", file=sys.stderr, flush=True)
            rows.append(plant(scratch, bug, baseline=not a.no_baseline))
            r = rows[-1]
            print(f"  caught by {len(r['caught_by'])} tests ({len(r['caught_end_to_end'])} end to end), "
                  f"{r['seconds']} s", file=sys.stderr, flush=True)
    finally:
        if not a.scratch:
            shutil.rmtree(scratch, ignore_errors=True)
    print(report_markdown(rows), end="")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2) + "\n")
    weak = [r["bug"] for r in rows
            if len(r["caught_by"]) < 2 or (not r["caught_end_to_end"] and not r["note"])]
    return 1 if weak else 0


if __name__ == "__main__":
    sys.exit(main())
