"""Image transforms of the paper: shorter side to 256, random 224 crop for training, centre
crop for testing, ImageNet normalisation; and the jet colour map of depth used by the
depth-image models (RGB-D PoseNet's depth stream). All sizes are configurable so CPU work
can use small images.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from fusionloc.errors import ConfigError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass
class ImageConfig:
    """resize: shorter side after resizing (px); crop: square crop side (px); jet range in m."""

    resize: int = 256
    crop: int = 224
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    jet_min_m: float = 0.5
    jet_max_m: float = 5.0
    # training only: brightness, contrast and saturation each scaled by a factor drawn from
    # [1 - s, 1 + s] (torchvision's ColorJitter(s, s, s), no hue); 0 = off (the paper's recipe)
    color_jitter: float = 0.0

    def __post_init__(self):
        if self.crop < 16 or self.resize < self.crop:
            raise ConfigError(
                f"expected crop >= 16 and resize >= crop, got resize={self.resize} crop={self.crop}"
            )
        if not 0.0 <= self.color_jitter <= 1.0:
            raise ConfigError(f"color_jitter {self.color_jitter}: expected a strength in [0, 1]")

    @classmethod
    def for_size(cls, size: int) -> ImageConfig:
        """The paper's 256/224 ratio at another crop size (e.g. 64 -> resize 73)."""
        return cls(resize=int(round(size * 256 / 224)), crop=size)


def resize_shorter(image: np.ndarray, size: int, nearest: bool = False) -> np.ndarray:
    """Resize (H, W[, C]) so that min(H, W) == size, keeping the aspect ratio."""
    h, w = image.shape[:2]
    s = size / min(h, w)
    out_wh = (max(size, int(round(w * s))), max(size, int(round(h * s))))
    if (w, h) == out_wh:
        return image
    interp = cv2.INTER_NEAREST if nearest else (cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    return cv2.resize(image, out_wh, interpolation=interp)


def crop_offsets(h: int, w: int, crop: int, rng: np.random.Generator | None) -> tuple[int, int]:
    """Top-left corner of a crop: random with `rng` (training), centred without (testing)."""
    if h < crop or w < crop:
        raise ConfigError(f"image {w}x{h} is smaller than the crop {crop}")
    if rng is None:
        return (h - crop) // 2, (w - crop) // 2
    return int(rng.integers(0, h - crop + 1)), int(rng.integers(0, w - crop + 1))


def to_normalized_tensor(rgb: np.ndarray, cfg: ImageConfig) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (3, H, W) float32, normalised by cfg.mean / cfg.std."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0)
    mean = torch.tensor(cfg.mean).view(3, 1, 1)
    std = torch.tensor(cfg.std).view(3, 1, 1)
    return (x - mean) / std


def color_jitter(rgb: np.ndarray, strength: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8 RGB with its brightness, contrast and saturation scaled, in that order,
    by factors drawn uniformly from [1 - strength, 1 + strength] with `rng` (three draws):
    torchvision's adjust_brightness / adjust_contrast / adjust_saturation on the uint8 image,
    as ColorJitter(strength, strength, strength) does them, in a fixed order so that the draws
    are a function of the generator alone. strength 0 returns the image unchanged, drawing nothing."""
    if strength <= 0:
        return rgb
    from torchvision.transforms.v2 import functional as F

    b, c, s = rng.uniform(max(0.0, 1.0 - strength), 1.0 + strength, 3)
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)
    x = F.adjust_saturation(F.adjust_contrast(F.adjust_brightness(x, float(b)), float(c)), float(s))
    return x.permute(1, 2, 0).numpy()


def jet_depth(depth_m: np.ndarray, d_min: float = 0.5, d_max: float = 5.0) -> np.ndarray:
    """(H, W) float32 metres (0 = invalid) -> (H, W, 3) uint8 RGB jet colour map; invalid
    pixels are black. Near = blue, far = red, linear in depth over [d_min, d_max]."""
    d = np.asarray(depth_m, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"expected an (H, W) depth map, got shape {d.shape}")
    scaled = np.clip((d - d_min) / (d_max - d_min), 0.0, 1.0)
    bgr = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_JET)
    rgb = np.ascontiguousarray(bgr[..., ::-1])
    rgb[d <= 0] = 0
    return rgb


def prepare_image(
    rgb: np.ndarray, cfg: ImageConfig, offsets: tuple[int, int] | None = None,
    rng: np.random.Generator | None = None, nearest: bool = False,
) -> tuple[torch.Tensor, tuple[int, int]]:
    """Resize the shorter side, crop (given offsets, else random with rng, else centre) and
    normalise. Returns the (3, crop, crop) tensor and the crop offsets used."""
    img = resize_shorter(rgb, cfg.resize, nearest=nearest)
    if offsets is None:
        offsets = crop_offsets(img.shape[0], img.shape[1], cfg.crop, rng)
    y, x = offsets
    img = img[y : y + cfg.crop, x : x + cfg.crop]
    if img.shape[:2] != (cfg.crop, cfg.crop):
        raise ValueError(f"crop offsets {offsets} fall outside the resized image {img.shape}")
    return to_normalized_tensor(img, cfg), offsets


def prepare_depth_image(
    depth_m: np.ndarray, cfg: ImageConfig, offsets: tuple[int, int] | None = None,
    rng: np.random.Generator | None = None,
) -> tuple[torch.Tensor, tuple[int, int]]:
    """Depth (H, W) metres -> jet colour map -> the same resize/crop/normalise as RGB
    (nearest-neighbour resize so invalid pixels do not bleed)."""
    jet = jet_depth(depth_m, cfg.jet_min_m, cfg.jet_max_m)
    return prepare_image(jet, cfg, offsets, rng, nearest=True)
