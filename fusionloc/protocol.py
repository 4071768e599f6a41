"""`fusionloc protocol`: the paper's per-scene protocol. For every scene under a root (the
real 7-Scenes, or `simloc render --scene sim7` output) and every model: train on the
scene's training split, evaluate best.pt on its test split, then write the Table II report.
Resumable per (scene, model): finished pairs are skipped, interrupted ones resumed.
"""

from __future__ import annotations

import copy
import logging
from pathlib import Path

from fusionloc.checkpoint import CheckpointError, load_checkpoint
from fusionloc.data import find_scenes
from fusionloc.evaluate import EvalConfig, evaluate
from fusionloc.report import write_report
from fusionloc.train import TrainConfig, train

log = logging.getLogger("fusionloc.protocol")


def run_protocol(root: str | Path, models: list[str], base: TrainConfig, out: str | Path,
                 eval_workers: int | None = None) -> Path:
    """Train and evaluate every (scene, model); returns the path of report.md.

    base: the training options shared by all runs (data, model and out are set per run);
    its max_val_frames limits validation during training only, evaluation uses every test
    frame.
    Layout: OUT/<scene>/<model>/{last.pt, best.pt, metrics.csv, eval_test/...}, OUT/report.md.
    """
    out = Path(out)
    scenes = find_scenes(root)
    evals = []
    for scene in scenes:
        for model in models:
            run = out / scene.name / model
            ev = run / "eval_test"
            evals.append(ev)
            if (ev / "metrics.json").is_file():
                log.info("%s / %s: done, skipped", scene.name, model)
                continue
            cfg = copy.deepcopy(base)
            cfg.data, cfg.model, cfg.out = str(scene), model, str(run)
            cfg.resume = False
            if (run / "last.pt").is_file():
                try:
                    last = load_checkpoint(run / "last.pt", expect_model=model)
                except CheckpointError as e:
                    raise ValueError(f"{e}; delete {run} to start this run again") from None
                if int(last["epoch"]) + 1 < cfg.epochs:
                    cfg.resume = True
                    train(cfg)
            else:
                train(cfg)
            evaluate(EvalConfig(data=str(scene), checkpoint=str(run / "best.pt"), split="test",
                                out=str(ev), device=base.device,
                                workers=base.workers if eval_workers is None else eval_workers,
                                progress=base.progress))
    return write_report(evals, out)
