"""The documentation site builds with `mkdocs build --strict`: a broken link or anchor, a page
missing from the navigation or a docstring the API reference cannot render fails the suite."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tests.conftest import ROOT

PAGES = ["index", "getting-started", "rendering", "sensors", "scenes", "format", "fusionloc", "study",
         "synthetic-then-real", "real-recording", "benchmarks", "development", "api/simloc", "api/fusionloc"]


def test_mkdocs_build_strict(tmp_path):
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (pip install -e '.[dev]')")
    pytest.importorskip("material", reason="mkdocs-material is not installed (pip install -e '.[dev]')")
    pytest.importorskip("mkdocstrings_handlers.python", reason="mkdocstrings-python is not installed")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1", PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, f"mkdocs build --strict failed:\n{p.stdout}\n{p.stderr}"
    assert "WARNING" not in p.stderr, p.stderr
    for page in PAGES:
        assert (tmp_path / "site" / page / "index.html").is_file() or page == "index", page
    assert (tmp_path / "site" / "index.html").is_file()
    # BENCHMARKS.md is included, not copied by hand: its figures are on the page
    html = (tmp_path / "site" / "benchmarks" / "index.html").read_text()
    assert "84.5" in html and "37.9x" in html
