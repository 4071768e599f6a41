"""Shared settings of the fusionloc tests."""

import warnings

import pytest

# `fusionloc train` options for a model small enough to train in seconds on the CPU (tiny box
# scenes of fusionloc.data.testing); the train/eval/report and promise tests share them.
TINY = ["--backbone", "resnet18", "--pretrained", "none", "--feat-dim", "32", "--fusion-dim",
        "32", "--point-net", "small", "--points", "128", "--image-size", "32", "--batch-size",
        "8", "--workers", "0", "--lr", "1e-3", "--no-progress"]


@pytest.fixture
def quiet():
    """Silence warnings (random-initialisation and library warnings) in the files that ask for
    it with `pytestmark = pytest.mark.usefixtures("quiet")`."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield
