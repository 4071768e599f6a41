"""Kinect v1-like colour camera: a pure numerical core `simulate_color` on an ideal RGB frame.

Effects, in the order applied, each switchable by name (the sensor's `off` list):

- ``motion_blur``: linear blur along the image motion of the frame centre during the exposure
  (`exposure_s`), from the trajectory's own velocity (ctx.T_world_cam_prev -> ctx.T_world_cam,
  ctx.fps) and an assumed scene depth `blur_depth_m` for the translational part. One kernel per
  frame (rotation about the optical axis is not modelled; projected with ctx.K_depth, which in the
  7scenes rig is 585/525 of the colour camera's focal length). A pose-to-pose jump no hand-held
  camera makes in one frame (faster than MAX_SPEED_M_S or MAX_TURN_RAD_S: poses sampled
  independently, a trajectory with a gap) is a cut and gets no blur, and the blur is at most
  MAX_BLUR_PX long, so no pose pair can ask for a kernel beyond what an exposure produces.
- ``exposure``: slow auto-exposure drift, gain exp(exposure_drift * g(t)), g a smooth
  unit-variance sum of sinusoids (periods 4-20 s) whose phases come from (seed, sequence): a
  function of the frame index, not of state, so frames can be made in any order.
- ``white_balance``: the same kind of drift on the red and blue gains (`wb_drift`).
- ``vignetting``: radial fall-off 1 - vignetting * r^2, r = 1 at the image corner.
- ``color_noise``: shot and read noise, sigma = shot * sqrt(v) + read per channel, v in [0, 1]
  (ICL-NUIM, Handa et al. 2014), times `color_noise_scale`.
- ``jpeg``: JPEG round trip at `jpeg_quality` (only when jpeg_quality > 0; 0 = off, default).

Drift needs ctx.seed, ctx.sequence and ctx.frame_index; it is skipped when they are None.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from simloc.errors import ParameterError
from simloc.sensors.base import FrameContext
from simloc.sensors.noise import GAUSS_LUT

COLOR_EFFECTS = ("motion_blur", "exposure", "white_balance", "vignetting", "color_noise", "jpeg")
# Beyond these speeds two consecutive poses are a cut, not motion. A hand-held 7-Scenes walk moves
# about 0.2 m/s and 45 deg/s (7.4 mm, 1.5 deg a frame at 30 frames/s); fast hand-held turns reach a
# few hundred deg/s and a walking camera 1-2 m/s.
MAX_SPEED_M_S = 5.0
MAX_TURN_RAD_S = float(np.radians(720.0))
MAX_BLUR_PX = 160.0  # longest streak drawn, px: a 720 deg/s turn in a 20 ms exposure at f = 585 moves 147 px


@dataclass(frozen=True)
class ColorParams:
    """Parameters of the colour camera (see the module docstring)."""

    color_noise_scale: float = 1.0
    shot_noise: tuple[float, float, float] = (0.0104, 0.0066, 0.0106)  # ICL-NUIM, per RGB
    read_noise: tuple[float, float, float] = (0.0045, 0.0038, 0.005)  # ICL-NUIM, per RGB
    exposure_s: float = 0.02  # shutter time for motion blur, seconds
    blur_depth_m: float = 2.0  # assumed depth for the translational part of the blur
    exposure_drift: float = 0.06  # std of the log gain
    wb_drift: float = 0.02  # std of the log red/blue gains
    vignetting: float = 0.25  # fall-off at the corner
    jpeg_quality: int = 0  # 0 = no compression artefacts
    off: tuple[str, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "off", tuple(self.off))
        object.__setattr__(self, "shot_noise", tuple(float(x) for x in self.shot_noise))
        object.__setattr__(self, "read_noise", tuple(float(x) for x in self.read_noise))
        if len(self.shot_noise) != 3 or len(self.read_noise) != 3:
            raise ParameterError("kinect_v1: shot_noise and read_noise need 3 values (R, G, B)")
        if self.color_noise_scale < 0 or self.exposure_s < 0 or not 0 <= self.jpeg_quality <= 100:
            raise ParameterError(
                "kinect_v1: need color_noise_scale >= 0, exposure_s >= 0, 0 <= jpeg_quality <= 100"
            )
        if not 0 <= self.vignetting < 1:
            raise ParameterError(f"kinect_v1: vignetting must be in [0, 1), got {self.vignetting}")

    def on(self, effect: str) -> bool:
        return effect not in self.off


# ---------------------------------------------------------------- pieces

def drift(seed: int, sequence: int, t_s: float, channel: int) -> float:
    """Smooth unit-variance function of time t_s, fixed by (seed, sequence, channel)."""
    g = np.random.default_rng(np.random.SeedSequence([int(seed), int(sequence), 0xC0105, channel]))
    periods = g.uniform(4.0, 20.0, 3)
    phases = g.uniform(0.0, 2 * np.pi, 3)
    return float(np.sqrt(2.0 / 3.0) * np.sum(np.sin(2 * np.pi * t_s / periods + phases)))


@functools.lru_cache(maxsize=4)
def vignette_map(h: int, w: int, k: float) -> np.ndarray:
    """(H, W) float32 radial fall-off 1 - k r^2, r = 1 at the corners."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    corner2 = max(((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2, 1e-12)
    r2 = ((u - (w - 1) / 2) ** 2 + (v - (h - 1) / 2) ** 2) / corner2
    return (1.0 - k * r2).astype(np.float32)


def blur_vector_px(ctx: FrameContext, shape, exposure_s: float, depth_m: float) -> np.ndarray:
    """Image motion (du, dv) px of the frame centre during the exposure, or zeros."""
    if ctx.T_world_cam is None or ctx.T_world_cam_prev is None or exposure_s <= 0:
        return np.zeros(2)
    T_prev_cur = np.linalg.inv(np.asarray(ctx.T_world_cam_prev)) @ np.asarray(ctx.T_world_cam)
    if is_cut(T_prev_cur, ctx.fps):
        return np.zeros(2)
    K = np.asarray(ctx.K_depth, dtype=np.float64)
    h, w = shape[:2]
    ray = np.linalg.solve(K, [(w - 1) / 2, (h - 1) / 2, 1.0])
    P_cur = ray * depth_m
    P_prev = T_prev_cur[:3, :3] @ P_cur + T_prev_cur[:3, 3]  # the same point in the previous frame
    if P_prev[2] <= 1e-6:
        return np.zeros(2)
    uv_cur = (K @ P_cur)[:2] / P_cur[2]
    uv_prev = (K @ P_prev)[:2] / P_prev[2]
    return (uv_cur - uv_prev) * (exposure_s * ctx.fps)


def is_cut(T_prev_cur: np.ndarray, fps: float) -> bool:
    """Whether the relative pose between consecutive frames is a jump no camera makes in one frame
    (faster than MAX_SPEED_M_S or MAX_TURN_RAD_S at `fps`), or not a finite pose at all."""
    T = np.asarray(T_prev_cur, np.float64)
    if not np.all(np.isfinite(T)) or not (np.isfinite(fps) and fps > 0):
        return True
    cos = np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return bool(np.linalg.norm(T[:3, 3]) * fps > MAX_SPEED_M_S or np.arccos(cos) * fps > MAX_TURN_RAD_S)


def line_kernel(vec_px: np.ndarray) -> np.ndarray | None:
    """Normalised kernel of a centred line segment `vec_px` long (at most MAX_BLUR_PX: a longer
    vector is shortened along its direction); None if shorter than 0.5 px or not finite."""
    vec_px = np.asarray(vec_px, np.float64)
    length = float(np.hypot(*vec_px))
    if not np.isfinite(length) or length < 0.5:
        return None
    if length > MAX_BLUR_PX:
        vec_px, length = vec_px * (MAX_BLUR_PX / length), MAX_BLUR_PX
    r = int(np.ceil(length / 2)) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
    n = int(np.ceil(length * 2)) + 1
    for t in np.linspace(-0.5, 0.5, n):
        x, y = r + t * vec_px[0], r + t * vec_px[1]
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    return k / k.sum()


@functools.lru_cache(maxsize=8)
def _noise_tables(shot: tuple, read: tuple, scale: float) -> np.ndarray:
    """(3, 65536) uint8: entry [c, v * 256 + b] = round(v + sigma_c(v) * G[b]), clipped to 0..255,
    sigma_c(v) = (shot_c sqrt(v / 255) + read_c) * 255 * scale, G the byte -> N(0, 1) table."""
    v = np.arange(256, dtype=np.float64)[:, None]
    g = GAUSS_LUT.astype(np.float64)[None, :]
    out = np.empty((3, 65536), np.uint8)
    for c in range(3):
        sig = (shot[c] * np.sqrt(v / 255.0) + read[c]) * 255.0 * scale
        out[c] = np.clip(np.rint(v + sig * g), 0, 255).astype(np.uint8).ravel()
    return out


def add_sensor_noise(img: np.ndarray, shot, read, scale: float, rng: np.random.Generator) -> np.ndarray:
    """Shot + read noise on an (H, W, 3) uint8 image by table look-up (one random byte a sample)."""
    tables = _noise_tables(tuple(shot), tuple(read), float(scale))
    b = np.frombuffer(rng.bytes(img.size), dtype=np.uint8).reshape(img.shape)
    idx = (img.astype(np.uint16) << 8) | b
    planes = cv2.split(idx)
    return cv2.merge([np.take(tables[c], planes[c]) for c in range(3)])  # take: 2x faster than [] here


# ---------------------------------------------------------------- the core

def simulate_color(rgb: np.ndarray, ctx: FrameContext, params: ColorParams,
                   rng: np.random.Generator) -> np.ndarray:
    """Kinect-v1-like colour from an ideal rendering.

    rgb: (H, W, 3) uint8 RGB. Returns (H, W, 3) uint8 RGB. Same inputs and rng state, same output.
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"kinect_v1 colour: expected (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
    p = params
    h, w = img.shape[:2]
    if p.on("motion_blur"):
        k = line_kernel(blur_vector_px(ctx, img.shape, p.exposure_s, p.blur_depth_m))
        if k is not None:
            img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REFLECT)

    gains = np.ones(3, np.float32)
    have_t = ctx.seed is not None and ctx.sequence is not None and ctx.frame_index is not None
    if have_t:
        t = ctx.frame_index / float(ctx.fps)
        if p.on("exposure") and p.exposure_drift > 0:
            gains *= np.float32(np.exp(p.exposure_drift * drift(ctx.seed, ctx.sequence, t, 0)))
        if p.on("white_balance") and p.wb_drift > 0:
            gains[0] *= np.exp(p.wb_drift * drift(ctx.seed, ctx.sequence, t, 1))
            gains[2] *= np.exp(p.wb_drift * drift(ctx.seed, ctx.sequence, t, 2))
    vig = p.on("vignetting") and p.vignetting > 0
    out = img
    if vig or np.any(gains != 1):  # exposure, white balance, vignetting: one gain per pixel
        v = vignette_map(h, w, float(p.vignetting)) if vig else np.ones((h, w), np.float32)
        gain_map = cv2.merge([v * gains[c] for c in range(3)])  # (numpy broadcasting is slow here)
        out = cv2.multiply(out, gain_map, dtype=cv2.CV_8U)
    if p.on("color_noise") and p.color_noise_scale > 0:
        out = add_sensor_noise(out, p.shot_noise, p.read_noise, p.color_noise_scale, rng)
    if p.on("jpeg") and p.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(out[..., ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, int(p.jpeg_quality)])
        if not ok:
            raise OSError("kinect_v1 colour: JPEG encoding failed")
        out = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
    return np.ascontiguousarray(out)
