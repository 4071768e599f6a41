"""Training on several processes (torchrun; NCCL on CUDA, gloo on the CPU): the process
group and the few collectives the trainer needs, each a no-op in a single process.

Every rank takes every decision that can stop a run (a run folder to refuse, one it cannot
create) and the ranks agree before going on, so that no rank waits in a collective for one
that has already failed. Validation is sharded over the ranks, so no rank waits long in a
barrier; the group's timeout (FUSIONLOC_DIST_TIMEOUT_S, default two hours) is far above what
a sharded validation or a checkpoint write takes.
"""

from __future__ import annotations

import logging
import os
from datetime import timedelta

import numpy as np
import torch
import torch.distributed as dist

from fusionloc.errors import FusionlocError

log = logging.getLogger("fusionloc.training.distributed")
DEFAULT_TIMEOUT_S = 7200.0


def dist_info() -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from torchrun's environment."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def launched() -> bool:
    """Started by torchrun (or another launcher that sets its variables), even with one
    process: the process group and DDP are then used, so `--nproc_per_node 1` runs NCCL."""
    return all(k in os.environ for k in ("RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT"))


def group_timeout() -> timedelta:
    raw = os.environ.get("FUSIONLOC_DIST_TIMEOUT_S", str(DEFAULT_TIMEOUT_S))
    try:
        seconds = float(raw)
    except ValueError:
        seconds = float("nan")
    if not (seconds > 0 and np.isfinite(seconds)):
        raise FusionlocError(f"FUSIONLOC_DIST_TIMEOUT_S={raw!r}: expected a positive number of seconds")
    return timedelta(seconds=seconds)


def init_group(device: torch.device) -> None:
    """The process group for torchrun's environment: NCCL on CUDA, gloo otherwise."""
    backend = "nccl" if device.type == "cuda" else "gloo"
    dist.init_process_group(backend, timeout=group_timeout())
    if dist.get_rank() == 0:
        log.info("process group: %s, world size %d", backend, dist.get_world_size())


def active() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def agree(error: str | None) -> None:
    """Collective: raise FusionlocError on every rank when any rank has an error (each rank
    passes its own, or None). The message is the lowest failing rank's."""
    if not active():
        if error:
            raise FusionlocError(error)
        return
    errors: list = [None] * dist.get_world_size()
    dist.all_gather_object(errors, error)
    if error:
        raise FusionlocError(error)
    for rank, e in enumerate(errors):
        if e:
            raise FusionlocError(f"rank {rank}: {e}")


def gather_arrays(parts: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Collective: each rank's arrays concatenated in rank order (one process: unchanged)."""
    if not active():
        return parts
    every: list = [None] * dist.get_world_size()
    dist.all_gather_object(every, parts)
    return {k: np.concatenate([p[k] for p in every]) for k in parts}


def broadcast_buffers(module: torch.nn.Module) -> None:
    """Collective: every rank takes rank 0's buffers (BatchNorm running statistics)."""
    if active():
        for b in module.buffers():
            dist.broadcast(b, 0)


def barrier() -> None:
    if active():
        dist.barrier()
