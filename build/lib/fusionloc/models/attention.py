"""AtLoc's self-attention block on a feature vector (Wang et al. 2019), as FusionLoc uses it:
g, theta, phi = Linear(C, C/8); f = phi theta^T (C/8 x C/8), softmax over the last axis,
y = f g, out = W(y) + x with W = Linear(C/8, C)."""

from __future__ import annotations

import torch
from torch import nn


class SelfAttention(nn.Module):
    """(B, C) -> (B, C). The C/8-vectors are treated as C/8 tokens of size 1, so the
    attention map is (B, C/8, C/8), as in AtLoc's code."""

    def __init__(self, channels: int, reduction: int = 8):
        super().__init__()
        if channels % reduction:
            raise ValueError(f"channels ({channels}) must be a multiple of {reduction}")
        c = channels // reduction
        self.g = nn.Linear(channels, c)
        self.theta = nn.Linear(channels, c)
        self.phi = nn.Linear(channels, c)
        self.W = nn.Linear(c, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 2:
            raise ValueError(f"expected (B, C) features, got {tuple(x.shape)}")
        g = self.g(x).unsqueeze(-1)  # (B, c, 1)
        theta = self.theta(x).unsqueeze(-1)  # (B, c, 1)
        phi = self.phi(x).unsqueeze(-1)  # (B, c, 1)
        f = torch.softmax(phi @ theta.transpose(1, 2), dim=-1)  # (B, c, c)
        y = (f @ g).squeeze(-1)  # (B, c)
        return self.W(y) + x
