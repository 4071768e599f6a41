"""Passive stereo depth: a rectified pair rendered from the scene, matched with OpenCV's
StereoSGBM (semi-global matching, Hirschmüller 2008), so the depth has the real failure modes
of stereo: holes on texture-less and repetitive surfaces, occlusion holes beside foreground
edges, quantised disparity, and noise that grows as z^2.

The right camera sits `baseline` metres along the left camera's +x axis with the same
orientation and intrinsics (a rectified pair); the left camera is the depth camera.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from simloc.errors import ParameterError, SimlocError
from simloc.sensors.base import SENSORS, FrameContext, SensorModel


@dataclass
class StereoParams:
    baseline: float = 0.075  # metres
    num_disparities: int | None = None  # search range in px, multiple of 16; None: enough for min_depth
    block_size: int = 5  # matching window, odd
    uniqueness: int = 10  # percent margin of the best match over the second best
    speckle_window: int = 100  # px: connected regions smaller than this are removed
    speckle_range: int = 2  # disparity units (1/16 px) allowed inside a region
    lr_max_diff: int = 1  # left-right consistency check, px (-1 = off)
    image_noise: float = 2.0  # Gaussian noise (8-bit DN) added to both images before matching
    min_depth: float = 0.5
    max_depth: float = 6.0

    def disparities(self, fx: float) -> int:
        """The search range: given, or the smallest multiple of 16 that reaches min_depth."""
        if self.num_disparities is not None:
            return int(self.num_disparities)
        return max(16, int(np.ceil(fx * self.baseline / self.min_depth / 16.0)) * 16)


def sgbm_depth(left: np.ndarray, right: np.ndarray, fx: float, p: StereoParams) -> np.ndarray:
    """Depth (H, W) float32 metres (0 = invalid) from a rectified RGB pair (H, W, 3) uint8."""
    nd = p.disparities(fx)
    if nd % 16 or nd <= 0:
        raise ParameterError(f"num_disparities must be a positive multiple of 16, got {nd}")
    if p.block_size % 2 == 0 or p.block_size < 1:
        raise ParameterError(f"block_size must be odd and positive, got {p.block_size}")
    gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    bs = p.block_size
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=nd, blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs,
        disp12MaxDiff=p.lr_max_diff, uniquenessRatio=p.uniqueness, speckleWindowSize=p.speckle_window,
        speckleRange=p.speckle_range, mode=cv2.STEREO_SGBM_MODE_SGBM,
    )
    disp = sgbm.compute(gl, gr).astype(np.float32) / 16.0  # fixed point, 4 fractional bits
    depth = np.zeros_like(disp)
    ok = disp > 0.5
    depth[ok] = fx * p.baseline / disp[ok]
    depth[(depth < p.min_depth) | (depth > p.max_depth)] = 0.0
    # the left-most num_disparities columns have no match candidates
    depth[:, :nd] = 0.0
    return depth


@SENSORS.register("stereo")
class StereoSensor(SensorModel):
    """Depth from a rendered rectified stereo pair through StereoSGBM (see module docstring)."""

    name = "stereo"
    native_size = (640, 480)  # pixel sizes are on the physical 640x480 grid (simloc.sensors.scale)

    def __init__(self, **params):
        try:
            self.p = StereoParams(**params)
        except TypeError as e:
            known = ", ".join(StereoParams.__dataclass_fields__)
            raise ParameterError(f"stereo: {e}; parameters are {known}") from None
        if self.p.baseline <= 0:
            raise ParameterError(f"stereo: baseline must be positive, got {self.p.baseline}")

    def params(self) -> dict:
        return asdict(self.p)

    def depth(self, depth_m: np.ndarray, ctx: FrameContext, rng: np.random.Generator) -> np.ndarray:
        if ctx.render_view is None or ctx.T_world_cam is None:
            raise SimlocError("the stereo sensor renders a second camera, so it needs a renderer: use "
                              "`simloc render --sensor stereo` (simloc degrade cannot make stereo depth)")
        K = ctx.K_depth
        left = ctx.rgb if ctx.rgb is not None else ctx.render_view(ctx.T_world_cam, K)[0]
        T_cam_right = np.eye(4)
        T_cam_right[0, 3] = self.p.baseline
        right, _ = ctx.render_view(ctx.T_world_cam @ T_cam_right, K)
        if self.p.image_noise > 0:
            left = np.clip(left + rng.normal(0, self.p.image_noise, left.shape), 0, 255).astype(np.uint8)
            right = np.clip(right + rng.normal(0, self.p.image_noise, right.shape), 0, 255).astype(np.uint8)
        return sgbm_depth(left, right, float(K[0, 0]), self.p)
