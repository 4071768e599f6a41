"""The pose regressors: FusionLoc and its baselines, registered by name in MODELS.

Every model maps a batch dict to (B, 6) = translation (3, normalised units) and
log-quaternion (3). Inputs (present in the batch when a model lists them in `inputs`):
  image        (B, 3, S, S) ImageNet-normalised RGB
  depth_image  (B, 3, S, S) jet colour map of depth, normalised the same way
  points       (B, N, 3) pseudo-LiDAR points, metres, depth-camera frame
Dropout sits in nn.Dropout modules, so it is off in eval() (the AtLoc/MapNet bug of
calling F.dropout without training=self.training, which keeps dropout on at test time, cannot happen).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from fusionloc.errors import ConfigError
from fusionloc.models.attention import SelfAttention
from fusionloc.models.backbones import ResNetTrunk
from fusionloc.models.pointnet2 import PointEncoder, PointNetConfig
from simloc.format.registry import Registry

MODELS: Registry = Registry("model")


@dataclass
class ModelConfig:
    """Network options; the defaults are the paper's (ResNet34, FC-1024, attention,
    PointNet++ SSG + PointNet 1024 with theta). `pretrained`: 'auto' (ImageNet weights when
    cached or downloadable, else random initialisation with a warning), 'imagenet' (fail
    without them), 'none' or a PATH. theta_dim: width of the point stream's theta MLP after
    its max pool (0: none; configs saved before theta existed read as 0)."""

    backbone: str = "resnet34"
    pretrained: str = "auto"
    feat_dim: int = 1024
    attention: bool = True
    dropout: float = 0.5
    fusion_dim: int = 1024
    point: PointNetConfig = field(default_factory=PointNetConfig)
    theta_dim: int = 1024

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        d = dict(d)
        point = PointNetConfig(**d.pop("point", {}))
        d.setdefault("theta_dim", 0)  # written before the theta MLP existed
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown model config keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(point=point, **d)


class PoseHead(nn.Module):
    """Dropout, then two linear layers: translation (3) and log-quaternion (3) -> (B, 6)."""

    def __init__(self, in_dim: int, dropout: float):
        super().__init__()
        self.drop = nn.Dropout(dropout)
        self.fc_t = nn.Linear(in_dim, 3)
        self.fc_q = nn.Linear(in_dim, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.drop(x)
        return torch.cat([self.fc_t(x), self.fc_q(x)], dim=1)


class ImageStream(nn.Module):
    """ResNet trunk -> FC(feat_dim) -> ReLU [-> AtLoc self-attention]: (B, 3, S, S) -> (B, feat_dim)."""

    def __init__(self, cfg: ModelConfig, attention: bool):
        super().__init__()
        self.trunk = ResNetTrunk(cfg.backbone, cfg.pretrained)
        self.fc = nn.Linear(self.trunk.out_dim, cfg.feat_dim)
        self.attn = SelfAttention(cfg.feat_dim) if attention else nn.Identity()
        self.out_dim = cfg.feat_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.attn(torch.relu(self.fc(self.trunk(x))))


class PoseModel(nn.Module):
    inputs: tuple[str, ...] = ()

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg

    def check_batch(self, batch: dict) -> None:
        for k in self.inputs:
            if k not in batch:
                raise ValueError(f"{type(self).__name__} needs batch[{k!r}]; got keys {sorted(batch)}")


@MODELS.register("fusionloc")
class FusionLoc(PoseModel):
    """RGB stream (ResNet -> FC-1024 -> attention) beside the point stream (PointNet++ SA ->
    PointNet with theta), concatenated, FC(fusion_dim) + ReLU, pose head."""

    inputs = ("image", "points")

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        self.rgb = ImageStream(cfg, attention=cfg.attention)
        self.pts = PointEncoder(cfg.point, cfg.theta_dim)
        self.fuse = nn.Linear(self.rgb.out_dim + self.pts.out_dim, cfg.fusion_dim)
        self.head = PoseHead(cfg.fusion_dim, cfg.dropout)

    def forward(self, batch: dict) -> torch.Tensor:
        self.check_batch(batch)
        f = torch.cat([self.rgb(batch["image"]), self.pts(batch["points"])], dim=1)
        return self.head(torch.relu(self.fuse(f)))


@MODELS.register("pointnet_pose")
class PointNetPose(PoseModel):
    """Point stream alone (PointNet++ SA -> PointNet with theta) + FC pose head."""

    inputs = ("points",)

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        self.pts = PointEncoder(cfg.point, cfg.theta_dim)
        self.head = PoseHead(self.pts.out_dim, cfg.dropout)

    def forward(self, batch: dict) -> torch.Tensor:
        self.check_batch(batch)
        return self.head(self.pts(batch["points"]))


@MODELS.register("depth_posenet")
class DepthPoseNet(PoseModel):
    """Jet-coloured depth -> ResNet -> FC(feat_dim) + ReLU -> pose head (RGB-D PoseNet's
    depth stream, Li et al. 2018)."""

    inputs = ("depth_image",)

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        self.depth = ImageStream(cfg, attention=False)
        self.head = PoseHead(self.depth.out_dim, cfg.dropout)

    def forward(self, batch: dict) -> torch.Tensor:
        self.check_batch(batch)
        return self.head(self.depth(batch["depth_image"]))


@MODELS.register("posenet")
class PoseNet(PoseModel):
    """RGB only, AtLoc-style: ResNet -> FC(feat_dim) + ReLU -> attention -> pose head."""

    inputs = ("image",)

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        self.rgb = ImageStream(cfg, attention=cfg.attention)
        self.head = PoseHead(self.rgb.out_dim, cfg.dropout)

    def forward(self, batch: dict) -> torch.Tensor:
        self.check_batch(batch)
        return self.head(self.rgb(batch["image"]))


@MODELS.register("rgbd_posenet")
class RGBDPoseNet(PoseModel):
    """Two CNN streams (RGB and jet depth, Li et al. 2018), concatenated, FC + ReLU, pose head."""

    inputs = ("image", "depth_image")

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        self.rgb = ImageStream(cfg, attention=False)
        self.depth = ImageStream(cfg, attention=False)
        self.fuse = nn.Linear(2 * cfg.feat_dim, cfg.fusion_dim)
        self.head = PoseHead(cfg.fusion_dim, cfg.dropout)

    def forward(self, batch: dict) -> torch.Tensor:
        self.check_batch(batch)
        f = torch.cat([self.rgb(batch["image"]), self.depth(batch["depth_image"])], dim=1)
        return self.head(torch.relu(self.fuse(f)))


def weights_used(model: nn.Module) -> str:
    """How the model's image backbones were initialised: 'imagenet', 'random', 'file PATH',
    'checkpoint' (joined with '+' when they differ), or 'n/a' without an image backbone."""
    kinds = sorted({m.weights for m in model.modules() if isinstance(m, ResNetTrunk)})
    return "+".join(kinds) if kinds else "n/a"


def build_model(name: str, cfg: ModelConfig | None = None) -> PoseModel:
    """The model registered as `name` (unknown names raise UnknownNameError listing them)."""
    return MODELS.get(name)(cfg or ModelConfig())
