"""One rank of a two-process gloo training, for tests/fusionloc/test_fusionloc_ddp.py (run as
a script with torchrun's variables RANK, WORLD_SIZE, MASTER_ADDR, MASTER_PORT set).

    python ddp_worker.py SCENE OUT RESULT.json [OUT RESULT.json ...]

For each OUT in turn, in one process group (the ranks start once for several runs: each start
imports torch), trains pointnet_pose for two epochs through `fusionloc.training.train`'s Trainer,
then writes to its RESULT.json what the test compares across ranks: the loss's beta and gamma, a
checksum of the weights, the optimiser steps, and the validation frames seen; or the error that
stopped this rank.
"""

from __future__ import annotations

import json
import os
import sys
import warnings

import torch

from fusionloc.data.dataset import DataConfig
from fusionloc.data.pointcloud import SamplingConfig
from fusionloc.data.transforms import ImageConfig
from fusionloc.errors import FusionlocError
from fusionloc.models import ModelConfig
from fusionloc.models.pointnet2 import PointNetConfig
from fusionloc.training import distributed
from fusionloc.training.train import TrainConfig, Trainer


def run(scene: str, out: str, rank: int, world: int) -> dict:
    cfg = TrainConfig(data=scene, model="pointnet_pose", out=out, epochs=2, batch_size=8,
                      workers=0, progress=False, lr=1e-2,
                      model_config=ModelConfig(pretrained="none", point=PointNetConfig.small(),
                                               theta_dim=16),
                      data_config=DataConfig(image=ImageConfig.for_size(32),
                                             sampling=SamplingConfig(num_points=64)))
    try:
        tr = Trainer(cfg, torch.device("cpu"), rank, world).build()
        best = tr.run()
        steps = int(tr.opt.state_dict()["state"][0]["step"].item())
        return {"beta": tr.crit.beta.item(), "gamma": tr.crit.gamma.item(),
                "weights": float(sum(p.double().sum() for p in tr.model.parameters())),
                "steps": steps, "val_frames": best.get("frames"),
                "val_median": best.get("median_translation_m"),
                "samples_per_rank": len(tr.sampler)}
    except FusionlocError as e:
        return {"error": str(e)}


def main(scene: str, *jobs: str) -> int:
    warnings.simplefilter("ignore")
    torch.set_num_threads(1)
    rank, world, _ = distributed.dist_info()
    distributed.init_group(torch.device("cpu"))
    try:
        for out, result in zip(jobs[::2], jobs[1::2]):
            res = run(scene, out, rank, world)
            with open(result, "w") as f:
                json.dump(res, f)
    finally:
        torch.distributed.destroy_process_group()
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main(*sys.argv[1:]))
