"""`fusionloc predict`: the camera-to-world pose of one RGB-D frame from a checkpoint, for
applications that plug the model in. Uses the same test-time pipeline as `fusionloc eval`
(centre crop, point sampling seeded by the checkpoint's seed), so both agree on a frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from fusionloc.data.dataset import decode_frame, make_sample
from fusionloc.data.poses import qexp, tq_to_pose
from fusionloc.errors import ConfigError
from fusionloc.evaluation.inference import resolve_device
from fusionloc.evaluation.refine import REFINE_METHODS, IcpConfig, PointMap, refine_pose
from fusionloc.models.checkpoint import configs_from_checkpoint, load_checkpoint, model_from_checkpoint
from simloc.format import (
    CameraRig,
    read_camera_json,
    read_color,
    read_depth_png,
)


def check_frame_size(rig: CameraRig, color: np.ndarray | None, depth: np.ndarray | None,
                     color_name: str | None = None, depth_name: str | None = None,
                     camera_name: str | None = None) -> None:
    """Colour (H, W, 3) and depth (H, W) must both be of the camera's size: ConfigError naming
    the file (when given) and both sizes otherwise."""
    cam = f"{rig.width}x{rig.height}"
    where = camera_name or "the checkpoint's camera"
    if depth is not None and depth.shape != (rig.height, rig.width):
        raise ConfigError(
            f"{depth_name or 'depth'}: depth is {depth.shape[1]}x{depth.shape[0]} but {where} is "
            f"{cam}; pass --camera with this frame's camera.json")
    if color is not None and color.shape[:2] != (rig.height, rig.width):
        also = " (as the depth image is)" if depth is not None else ""
        raise ConfigError(
            f"{color_name or 'colour'}: colour image is {color.shape[1]}x{color.shape[0]} but "
            f"{where} is {cam}{also}; colour and depth must be of the camera's size")


@dataclass
class Predictor:
    """A loaded checkpoint, ready for frames. `rig`: the camera of the frames (default: the
    training data's camera stored in the checkpoint, else the 7-Scenes defaults)."""

    model: torch.nn.Module
    ckpt: dict
    rig: CameraRig
    device: torch.device

    @classmethod
    def load(cls, checkpoint: str | Path, camera: str | Path | None = None,
             device: str = "cpu") -> Predictor:
        ckpt = load_checkpoint(checkpoint)
        model = model_from_checkpoint(ckpt, str(checkpoint))
        dev = resolve_device(device)
        model.to(dev).eval()
        if camera is not None:
            rig = read_camera_json(camera)
        elif "rig" in ckpt:
            rig = CameraRig.from_json(ckpt["rig"], source=f"{checkpoint} (rig)")
        else:
            rig = CameraRig.seven_scenes_default()
        return cls(model, ckpt, rig, dev)

    @torch.no_grad()
    def predict(self, color: np.ndarray | None, depth: np.ndarray | None) -> np.ndarray:
        """color (H, W, 3) uint8 RGB, depth (H, W) float32 metres -> T_world_cam (4, 4)."""
        dcfg, norm = configs_from_checkpoint(self.ckpt)
        check_frame_size(self.rig, color, depth)
        dec = decode_frame(color, depth, self.rig, self.model.inputs, dcfg)
        rng = np.random.default_rng([int(self.ckpt.get("seed", 0))])
        sample = make_sample(dec, dcfg, rng, train=False)
        x = {k: sample[k][None].to(self.device) for k in self.model.inputs}
        y = self.model(x).float().cpu().double()[0].numpy()
        return tq_to_pose(norm.denormalize(y[:3]), qexp(y[3:]))


def predict_files(checkpoint: str, color: str | None, depth: str | None,
                  camera: str | None = None, device: str = "cpu") -> np.ndarray:
    """T_world_cam (4, 4) of the frame in the given PNG files."""
    return _predict_files_with(Predictor.load(checkpoint, camera, device), color, depth, camera)


def _predict_files_with(p: Predictor, color: str | None, depth: str | None, camera: str | None) -> np.ndarray:
    needs = set(p.model.inputs)
    if "image" in needs and not color:
        raise ConfigError(f"model {p.ckpt['model']!r} needs --color")
    if needs & {"points", "depth_image"} and not depth:
        raise ConfigError(f"model {p.ckpt['model']!r} needs --depth")
    c = read_color(color) if color and "image" in needs else None
    d = None
    if depth and needs & {"points", "depth_image"}:
        d = read_depth_png(depth, scale=p.rig.depth_scale)
    check_frame_size(p.rig, c, d, color, depth, camera)
    return p.predict(c, d)


def predict_and_refine_files(checkpoint: str, color: str | None, depth: str | None, camera: str | None,
                             device: str, refine: str, map_path: str | None):
    """`fusionloc predict --refine icp --map MAP`: (regressed T_world_cam, IcpResult)."""
    if refine not in REFINE_METHODS:
        raise ConfigError(f"--refine {refine!r}: expected one of {', '.join(REFINE_METHODS)}")
    if not map_path:
        raise ConfigError("--refine icp needs --map MAP.ply (a mesh or point cloud of the scene)")
    if not depth:
        raise ConfigError("--refine icp needs --depth (the frame's depth is aligned to the map)")
    p = Predictor.load(checkpoint, camera, device)
    T = _predict_files_with(p, color, depth, camera)
    d = read_depth_png(depth, scale=p.rig.depth_scale)
    return T, refine_pose(PointMap.from_file(map_path, IcpConfig()), d, p.rig.depth, T)
