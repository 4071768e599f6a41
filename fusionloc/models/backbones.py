"""Image backbones looked up by name (ResNet18/34/50 from torchvision), with their
classifier removed, and the loading of pretrained weights.

Weights: 'auto' (the default) takes ImageNet weights when the file is cached or can be
downloaded, and otherwise initialises randomly with a loud warning; 'imagenet' uses
torchvision's weights API and fails clearly without the file; a PATH loads a torchvision
ResNet state dict saved with `torch.save`; 'none' initialises randomly (with a warning, since
the paper fine-tunes ImageNet weights). `ResNetTrunk.weights` says which was used.
"""

from __future__ import annotations

import logging
import os
import socket
import warnings
from pathlib import Path

import torch
import torchvision
from torch import nn

from fusionloc.errors import FusionlocError
from simloc.format.registry import Registry

log = logging.getLogger("fusionloc.backbones")

BACKBONES: Registry = Registry("backbone")


class PretrainedWeightsError(FusionlocError, ValueError):
    """Pretrained weights were asked for but cannot be found or loaded."""


@BACKBONES.register("resnet18")
def _resnet18():
    return torchvision.models.resnet18(weights=None), torchvision.models.ResNet18_Weights.IMAGENET1K_V1


@BACKBONES.register("resnet34")
def _resnet34():
    return torchvision.models.resnet34(weights=None), torchvision.models.ResNet34_Weights.IMAGENET1K_V1


@BACKBONES.register("resnet50")
def _resnet50():
    return torchvision.models.resnet50(weights=None), torchvision.models.ResNet50_Weights.IMAGENET1K_V2


# Weight files that could not be had in this process: 'auto' tries each download once.
_UNAVAILABLE: dict[str, str] = {}


def cached_weights_path(weights) -> Path:
    """Where torchvision keeps the file of `weights` (under $TORCH_HOME/hub/checkpoints)."""
    return Path(torch.hub.get_dir()) / "checkpoints" / Path(weights.url).name


def _imagenet_state_dict(weights) -> dict:
    filename = Path(weights.url).name
    cached = cached_weights_path(weights)
    if cached.is_file():
        try:
            return torch.load(cached, map_location="cpu", weights_only=True)
        except Exception as e:
            raise PretrainedWeightsError(
                f"{cached}: cannot load cached ImageNet weights ({type(e).__name__}: {e}); "
                "delete the file to download it again") from None
    if filename in _UNAVAILABLE:
        raise PretrainedWeightsError(_UNAVAILABLE[filename])
    old = socket.getdefaulttimeout()
    socket.setdefaulttimeout(15)
    try:
        return weights.get_state_dict(progress=False)
    except Exception as e:  # network errors come in many types
        _UNAVAILABLE[filename] = (
            f"ImageNet weights {filename} are not cached at {cached} and cannot be downloaded "
            f"({type(e).__name__}: {e}). Put the file there, pass --pretrained PATH to a "
            "torchvision ResNet state dict, or --pretrained none to start from random weights.")
        raise PretrainedWeightsError(_UNAVAILABLE[filename]) from None
    finally:
        socket.setdefaulttimeout(old)


def load_state_dict_file(path: str | os.PathLike) -> dict:
    """A torchvision ResNet state dict saved with torch.save (optionally inside a dict under
    'state_dict'); loaded with weights_only=True."""
    path = Path(path)
    if not path.is_file():
        raise PretrainedWeightsError(f"{path}: pretrained weights file not found")
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise PretrainedWeightsError(f"{path}: cannot load weights ({type(e).__name__}: {e})") from None
    if isinstance(sd, dict) and "state_dict" in sd and isinstance(sd["state_dict"], dict):
        sd = sd["state_dict"]
    if not isinstance(sd, dict):
        raise PretrainedWeightsError(f"{path}: expected a state dict, got {type(sd).__name__}")
    return sd


class ResNetTrunk(nn.Module):
    """ResNet without its classifier: (B, 3, H, W) -> (B, out_dim) after global average pool."""

    def __init__(self, name: str = "resnet34", pretrained: str = "none"):
        super().__init__()
        net, weights = BACKBONES.get(name)()
        self.weights = "random"
        if pretrained == "imagenet":
            sd, self.weights = _imagenet_state_dict(weights), "imagenet"
        elif pretrained == "auto":
            try:
                sd, self.weights = _imagenet_state_dict(weights), "imagenet"
            except PretrainedWeightsError as e:
                sd = None
                msg = (f"{name}: NO IMAGENET WEIGHTS, training from RANDOM INITIALISATION "
                       f"(--pretrained auto): {e}")
                warnings.warn(msg, stacklevel=2)
        elif pretrained == "none-quiet":  # weights come from a checkpoint right after
            sd, self.weights = None, "checkpoint"
        elif pretrained in ("none", "", None):
            sd = None
            warnings.warn(
                f"{name}: random initialisation (no pretrained weights); the paper fine-tunes "
                "ImageNet weights", stacklevel=2,
            )
        else:
            sd, self.weights = load_state_dict_file(pretrained), f"file {pretrained}"
        if sd is not None:
            sd = {k: v for k, v in sd.items() if not k.startswith("fc.")}
            missing, unexpected = net.load_state_dict(sd, strict=False)
            missing = [k for k in missing if not k.startswith("fc.")]
            if missing or unexpected:
                raise PretrainedWeightsError(
                    f"pretrained weights do not fit {name}: missing {missing[:5]}, "
                    f"unexpected {unexpected[:5]}"
                )
        self.out_dim = net.fc.in_features
        net.fc = nn.Identity()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"expected images of shape (B, 3, H, W), got {tuple(x.shape)}")
        return self.net(x)
