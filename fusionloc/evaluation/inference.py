"""Running a model over frames: the device to run on, and predictions over a whole dataset in
the dataset's world frame with their errors (used by validation, `fusionloc eval` and
`fusionloc predict`)."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import DataLoader

from fusionloc.data.dataset import PoseDataset, worker_init
from fusionloc.data.poses import qexp
from fusionloc.errors import ConfigError
from fusionloc.evaluation.metrics import rotation_error_deg, translation_error
from simloc.format.progress import progress as show_progress


def resolve_device(name: str) -> torch.device:
    """'cpu' or 'cuda[:i]'; a clear error when CUDA is asked for without a GPU."""
    if name == "cpu":
        return torch.device("cpu")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(
                f"--device {name} was asked for but no CUDA GPU is available "
                "(torch.cuda.is_available() is False); use --device cpu")
        return torch.device(name)
    raise ConfigError(f"unknown device {name!r}; expected cpu or cuda")


@torch.no_grad()
def predict_dataset(model, ds: PoseDataset, device, batch_size: int, workers: int,
                    progress: bool = False, desc: str = "eval") -> dict:
    """Run `model` over `ds` in eval mode. Returns numpy arrays: index (N,), t_pred (N, 3)
    metres and q_pred (N, 4) in the dataset's world frame, t_true, q_true, t_err_m, r_err_deg.
    Runs in float32 on every device (no autocast), as `fusionloc predict` does, so that eval,
    validation and predict agree on a GPU too."""
    model.eval()
    loader = DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=workers,
                        worker_init_fn=worker_init, persistent_workers=False)
    out: dict[str, list] = {k: [] for k in ("index", "t_pred", "q_pred", "t_true", "q_true")}
    for batch in show_progress(loader, desc=desc, unit="batch", leave=False, disable=not progress):
        x = {k: batch[k].to(device) for k in model_inputs(model)}
        y = model(x).float().cpu().double()
        out["t_pred"].append(ds.norm.denormalize(y[:, :3].numpy()))
        out["q_pred"].append(qexp(y[:, 3:].numpy()))
        out["t_true"].append(batch["t"].double().numpy())
        out["q_true"].append(batch["q"].double().numpy())
        out["index"].append(batch["index"].numpy())
    res = {k: np.concatenate(v) for k, v in out.items()}
    res["t_err_m"] = translation_error(res["t_pred"], res["t_true"])
    res["r_err_deg"] = rotation_error_deg(res["q_pred"], res["q_true"])
    return res


def model_inputs(model) -> tuple[str, ...]:
    return getattr(model, "module", model).inputs
