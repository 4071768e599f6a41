"""ruff passes on the tree with the project's configuration (pyproject.toml), complexity limits
(C901, PLR0915) included, so a function that outgrows them fails the suite, not only `make lint`."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT


def test_ruff_passes():
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    if not Path(ruff).is_file():
        pytest.skip("ruff is not installed (pip install -e '.[dev]')")
    p = subprocess.run([ruff, "check", "--output-format", "concise", "simloc", "fusionloc", "scenes", "tests",
                        "benchmarks", "examples"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
