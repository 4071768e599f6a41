"""Shared fixtures.

torch is imported before anything imports OpenGL: in one process, Mesa's llvmpipe must come
after triton's LLVM (DESIGN §6). Tests that render in-process rely on this order.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

# Idle OpenMP threads sleep instead of spinning: on a loaded 2-core machine spinning made
# torch 5-6x slower (fusionloc sets the same when it is imported before torch).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402, F401  (import order matters, see above; pytest imports no OpenGL)

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
REALDATA = SHARED / "realdata"


def run_cli(*args, check=True, timeout=600, env=None):
    """Run `python -m simloc ARGS` in a fresh process; returns CompletedProcess."""
    e = dict(os.environ)
    e.update(env or {})
    p = subprocess.run([sys.executable, "-m", "simloc", *map(str, args)], capture_output=True, text=True,
                       timeout=timeout, env=e, cwd=ROOT)
    if check and p.returncode != 0:
        raise AssertionError(f"simloc {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stderr}")
    return p


@pytest.fixture(scope="session")
def room_built():
    from simloc.scene.build import build_scene
    from simloc.scene.library import resolve_scene

    return build_scene(resolve_scene("room"))


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """A small rendered room dataset: 3 sequences x 40 frames at 160x120, ideal sensor."""
    out = tmp_path_factory.mktemp("ds") / "room"
    run_cli("render", "--scene", "room", "--frames", 120, "--sequences", 3, "--test-sequences", 1,
            "--width", 160, "--height", 120, "--sensor", "ideal", "--out", out, "--workers", 1, "--no-progress")
    return out
