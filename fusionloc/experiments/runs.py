"""One resumable (dataset, model) cell: train into a run folder, evaluate last.pt (into
eval_test_last) and best.pt (into eval_test) on the test split. Shared by `fusionloc protocol`
and `fusionloc study`: a finished cell (its eval_test/metrics.json exists) is skipped, an
interrupted one resumes from last.pt."""

from __future__ import annotations

import copy
import logging
from pathlib import Path

from fusionloc.errors import FusionlocError
from fusionloc.evaluation.evaluate import EvalConfig, evaluate
from fusionloc.evaluation.report import read_metrics
from fusionloc.models import MODELS
from fusionloc.models.checkpoint import CheckpointError, load_checkpoint
from fusionloc.training.runlog import existing_run_files
from fusionloc.training.train import TrainConfig, train

log = logging.getLogger("fusionloc.experiments.runs")


def check_models(models: list[str], flag: str = "--models") -> None:
    """Every model name is known: checked before anything is rendered, degraded or trained."""
    known = ", ".join(MODELS.names())
    if not models:
        raise FusionlocError(f"{flag}: no model given; known: {known}")
    for m in models:
        if m not in MODELS.names():
            raise FusionlocError(f"{flag}: unknown model {m!r}; known: {known}")


def train_and_evaluate(data: str | Path, model: str, base: TrainConfig, run: str | Path,
                       eval_workers: int | None = None, eval_last: bool = True, figures: bool = True) -> dict:
    """Train `model` on `data` into `run` (resuming), evaluate best.pt (and with eval_last
    last.pt, into eval_test_last) on every test frame, with the evaluation's figures unless
    `figures` is False; returns best.pt's metrics.

    base.max_val_frames limits validation during training only.
    """
    run = Path(run)
    ev = run / "eval_test"
    if (ev / "metrics.json").is_file():
        log.info("%s / %s: done, skipped", Path(data).name, model)
        return read_metrics(ev / "metrics.json")
    cfg = copy.deepcopy(base)
    cfg.data, cfg.model, cfg.out = str(data), model, str(run)
    cfg.resume = False
    if (run / "last.pt").is_file():
        try:
            last = load_checkpoint(run / "last.pt", expect_model=model)
        except CheckpointError as e:
            raise FusionlocError(f"{e}; delete {run} to start this run again") from None
        if int(last["epoch"]) + 1 < cfg.epochs:
            cfg.resume = True
            train(cfg)
    else:
        # a run that stopped before its first checkpoint left nothing to lose
        cfg.force = set(existing_run_files(run)) <= {"config.json", "metrics.csv", "tensorboard"}
        train(cfg)
    workers = base.workers if eval_workers is None else eval_workers
    if eval_last:
        evaluate(EvalConfig(data=str(data), checkpoint=str(run / "last.pt"), split="test",
                            out=str(run / "eval_test_last"), device=base.device, workers=workers,
                            progress=base.progress, figures=figures))
    return evaluate(EvalConfig(data=str(data), checkpoint=str(run / "best.pt"), split="test", out=str(ev),
                               device=base.device, workers=workers, progress=base.progress, figures=figures))
