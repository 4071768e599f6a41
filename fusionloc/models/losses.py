"""MapNet's pose loss with learnable weights (Brahmbhatt et al. 2018), used by FusionLoc:

    L = |t - t*|_1 e^-beta + beta + |log q - log q*|_1 e^-gamma + gamma
"""

from __future__ import annotations

import torch
from torch import nn


class MapNetLoss(nn.Module):
    """Pose loss over a batch (L1 terms averaged over the batch, summed over axes).

    pred, target: (B, 6) = translation (3, normalised units) and log-quaternion (3).
    beta and gamma start at `beta0` and `gamma0` (MapNet/AtLoc: 0 and -3) and are learnt
    unless `learn` is False.
    """

    def __init__(self, beta0: float = 0.0, gamma0: float = -3.0, learn: bool = True):
        super().__init__()
        self.beta = nn.Parameter(torch.tensor(float(beta0)), requires_grad=learn)
        self.gamma = nn.Parameter(torch.tensor(float(gamma0)), requires_grad=learn)

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        if pred.shape != target.shape or pred.ndim != 2 or pred.shape[1] != 6:
            raise ValueError(
                f"expected pred and target of shape (B, 6), got {tuple(pred.shape)} "
                f"and {tuple(target.shape)}"
            )
        pred = pred.float()
        t_loss = (pred[:, :3] - target[:, :3]).abs().sum(dim=1).mean()
        q_loss = (pred[:, 3:] - target[:, 3:]).abs().sum(dim=1).mean()
        return (
            t_loss * torch.exp(-self.beta) + self.beta + q_loss * torch.exp(-self.gamma) + self.gamma
        )
