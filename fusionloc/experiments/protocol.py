"""`fusionloc protocol`: the paper's per-scene protocol. For every scene under a root (the
real 7-Scenes, or `simloc render --scene sim7` output) and every model: train on the
scene's training split (best.pt selected on held-out training frames by default), evaluate
best.pt and last.pt on its test split, then write the Table II report with both.
Resumable per (scene, model): finished pairs are skipped, interrupted ones resumed.
"""

from __future__ import annotations

from pathlib import Path

from fusionloc.evaluation.report import write_report
from fusionloc.experiments.runs import train_and_evaluate
from fusionloc.training.train import TrainConfig
from simloc.format import find_scenes


def run_protocol(root: str | Path, models: list[str], base: TrainConfig, out: str | Path,
                 eval_workers: int | None = None) -> Path:
    """Train and evaluate every (scene, model); returns the path of report.md.

    base: the training options shared by all runs (data, model and out are set per run);
    its max_val_frames limits validation during training only, evaluation uses every test
    frame.
    Layout: OUT/<scene>/<model>/{last.pt, best.pt, metrics.csv, eval_test/..., eval_test_last/...},
    OUT/report.md.
    """
    out = Path(out)
    scenes = find_scenes(root)
    evals = []
    for scene in scenes:
        for model in models:
            run = out / scene.name / model
            train_and_evaluate(scene, model, base, run, eval_workers)
            evals += [run / "eval_test", run / "eval_test_last"]
    return write_report(evals, out)
