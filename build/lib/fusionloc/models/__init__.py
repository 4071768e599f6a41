"""FusionLoc and its baselines, looked up by name: `build_model("fusionloc", ModelConfig())`."""

from fusionloc.models.backbones import BACKBONES, PretrainedWeightsError, ResNetTrunk
from fusionloc.models.networks import MODELS, ModelConfig, PoseModel, build_model

__all__ = [
    "BACKBONES", "MODELS", "ModelConfig", "PoseModel", "PretrainedWeightsError", "ResNetTrunk",
    "build_model",
]
