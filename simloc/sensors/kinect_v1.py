"""Kinect v1 (structured light) depth: a pure numerical core `simulate` and the registered
`kinect_v1` sensor, whose colour side is `simloc.sensors.color_camera`.

Effects, in the order they are applied, each switchable by name (`off=("shadows",)`) and
each with its source (the table in docs/sensors.md gives the formulas and defaults):

- ``lateral``: per-pixel shift of the sampling position, Gaussian with Nguyen et al. (2012)'s
  lateral sigma_L = 0.8 + 0.035 theta / (pi/2 - theta) px, spatially correlated over the
  correlation window, nearest-neighbour (integer) resampling as in ICL-NUIM (which uses 1/3 px)
  and simkinect (0.5 px, bilinear). Makes edges ragged; scaled by `noise_scale`.
- ``shadows``: IR shadow. The projector sits `baseline_m` to the right (+x) of the IR camera
  (BlenSor, render_kinect); a pixel is shadowed when a nearer surface blocks its projector ray,
  found from the depth map itself: along each row, pixel u with disparity d(u) = fx b / z is
  shadowed when some u' > u has u' - d(u') < u - d(u). Shadows therefore fall on the left of
  foreground edges, fx b (1/z_fg - 1/z_bg) px wide.
- ``window``: the stereo correlation window (simkinect's 9x9 filter; Kinect's block matcher) at
  depth discontinuities: where a pixel's disparity differs from the median of its `window_px`
  window (3 or 5) by more than half an edge jump, it takes the median, i.e. the side (near or
  far) that covers most of the window. Corners round off and structures thinner than about half
  the window vanish, as in real frames.
- ``noise``: random disparity error. Its standard deviation in depth is Nguyen et al.'s axial
  model sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 + 0.0001/sqrt(z) theta^2/(pi/2 - theta)^2 m
  (Khoshelham & Oude Elberink 2012: 1.425e-3 z^2), less the part that quantisation already
  contributes (step^2 / 12), so that the total error matches the measured figure. Added in
  inverse depth (disparity), correlated over `noise_cell_px` pixels (the correlation window;
  6 px makes 12-px planar patches as noisy as in the real TUM and NYU frames, see
  `simloc calibrate`); scaled by `noise_scale`.
- ``quantisation``: disparity rounded to 1/`subpixel` px with f = `ir_focal_px`, b = `baseline_m`
  (Khoshelham & Oude Elberink: 1/8 px, one step = 2.85e-3 z^2 m; simkinect and ICL-NUIM's 35130
  quantiser). Uniform steps in 1/z.
- ``edges``: no depth at depth discontinuities (the correlation window straddles a jump of more
  than `edge_jump_px` of disparity): the pixels on both sides, and with probability
  `edge_ragged_prob * noise_scale` one more pixel (ragged holes, as in real frames).
- ``grazing``: no depth where the angle between the viewing ray and the surface normal reaches
  `grazing_max_deg` (ICL-NUIM drops theta >= ~82 deg).
- ``range``: no depth outside [min_depth, max_depth]: 0.8-4.0 m, near mode 0.4-3.0 m
  (Kinect for Windows).
- ``materials``: no depth on pixels flagged IR-absorbing or specular by the scene.
- ``right_columns``: the `right_columns` right-most columns are 0 (real 7-Scenes depth).

Calibrated terms (`simloc calibrate --recording`; off by default, and then the output is the same
bytes): ``distortion`` (a smooth inverse-depth error), ``noise_gain`` per depth, ``dropout`` (holes in
blobs at a rate per depth) and ``appearance`` (holes where a probit model of the pixel's depth,
colour, edges, incidence and position puts them, in blobs: simloc.sensors.hole_model; it needs the
ideal colour of the depth camera's view, which the renderer hands over).

`noise_scale` scales the stochastic parts (lateral shift, disparity noise, ragged edges):
0 = deterministic, 1 = Kinect v1, above 1 worse. With every effect off the output is the input.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass, fields, replace

import cv2
import numpy as np

from simloc.errors import ParameterError
from simloc.sensors.base import (
    FLAG_IR_ABSORBING,
    FLAG_SPECULAR,
    SENSORS,
    FrameContext,
    SensorModel,
)
from simloc.sensors.color_camera import COLOR_EFFECTS, ColorParams, simulate_color
from simloc.sensors.hole_map import load_hole_map
from simloc.sensors.hole_model import COLOUR_FEATURES, HOLE_FEATURES, hole_features, hole_index
from simloc.sensors.noise import byte_normal, correlated_normal, upsample, upsample_gain

DEPTH_EFFECTS = (
    "lateral",
    "shadows",
    "window",
    "noise",
    "quantisation",
    "edges",
    "grazing",
    "range",
    "materials",
    "right_columns",
    "distortion",
    "dropout",
    "appearance",
)

# Random stream ids (frame_rng's `stream`) used by simloc for this sensor.
DEGRADE_STREAM = 31


@dataclass(frozen=True)
class KinectV1Params:
    """Parameters of the Kinect v1 depth model (see the module docstring for each effect)."""

    noise_scale: float = 1.0
    near_mode: bool = False
    min_depth: float | None = None  # metres; None: 0.8 (near mode 0.4)
    max_depth: float | None = None  # metres; None: 4.0 (near mode 3.0)
    off: tuple[str, ...] = ()  # names from DEPTH_EFFECTS (or colour effects) switched off
    baseline_m: float = 0.075  # IR projector to IR camera, projector at +x
    ir_focal_px: float = 585.0  # focal length of the physical IR camera (quantiser)
    subpixel: int = 8  # disparity resolution 1/subpixel px
    lateral_sigma_px: float = 0.8  # Nguyen et al. 2012, at theta = 0
    lateral_angle_coef: float = 0.035  # Nguyen et al. 2012
    noise_cell_px: int = 6  # correlation length (px) of the disparity noise and the shift
    window_px: int = 5  # correlation window used at discontinuities (odd)
    edge_jump_px: float = 1.5  # disparity jump (px) inside a 3x3 window that breaks matching
    edge_ragged_prob: float = 0.5  # chance that a pixel next to an edge hole is also lost
    grazing_max_deg: float = 82.0
    right_columns: int = 8
    # Calibrated terms (`simloc calibrate --recording`, a sensor profile). Their defaults switch them
    # off, and the output is then the same bytes as without them.
    noise_gain_depths: tuple[float, ...] = ()  # metres, ascending
    noise_gain: tuple[float, ...] = ()  # factor on the disparity noise sd there (linear between, flat beyond)
    distortion_sd: float = 0.0  # 1/m: sd of a smooth inverse-depth distortion (depth error ~ sd z^2)
    distortion_length_px: float = 40.0  # its correlation length: correlation exp(-(lag / L)^2)
    dropout_depths: tuple[float, ...] = ()  # metres, ascending
    dropout_rate: tuple[float, ...] = ()  # chance of a hole there (linear between), in blobs
    dropout_cell_px: int = 8  # size of the dropout blobs (correlation of the field), px
    hole_features: tuple[str, ...] = ()  # names from hole_model.HOLE_FEATURES
    hole_coef: tuple[float, ...] = ()  # probit coefficients: intercept, then one per feature
    hole_noise: float = 1.0  # sd of the blob field against the probit index (1: P = Phi(eta); 0: eta > 0)
    hole_cell_px: int = 8  # size of the appearance holes' blobs (correlation of the field), px
    hole_map: str | None = None  # a twin's hole map (.npz, simloc.sensors.hole_map) for the "surface" feature

    def __post_init__(self):
        object.__setattr__(self, "off", tuple(self.off))
        if self.noise_scale < 0:
            raise ParameterError(f"kinect_v1: noise_scale must be >= 0, got {self.noise_scale}")
        if self.window_px not in (1, 3, 5):
            raise ParameterError(f"kinect_v1: window_px must be 1, 3 or 5, got {self.window_px}")
        if self.noise_cell_px < 1:
            raise ParameterError(f"kinect_v1: noise_cell_px must be >= 1, got {self.noise_cell_px}")
        if self.subpixel < 1 or self.baseline_m <= 0 or self.ir_focal_px <= 0:
            raise ParameterError("kinect_v1: subpixel, baseline_m and ir_focal_px must be positive")
        _check_calibrated(self)
        lo, hi = self.depth_range()
        if not 0 <= lo < hi:
            raise ParameterError(f"kinect_v1: need 0 <= min_depth < max_depth, got {lo}, {hi}")

    def depth_range(self) -> tuple[float, float]:
        lo = self.min_depth if self.min_depth is not None else (0.4 if self.near_mode else 0.8)
        hi = self.max_depth if self.max_depth is not None else (3.0 if self.near_mode else 4.0)
        return float(lo), float(hi)

    def on(self, effect: str) -> bool:
        return effect not in self.off

    def quantisation_step_m(self, z_m):
        """Depth step of one disparity level at depth z: z^2 / (subpixel f b) metres."""
        return np.asarray(z_m, dtype=np.float64) ** 2 / (self.subpixel * self.ir_focal_px * self.baseline_m)


def _check_calibrated(p: KinectV1Params) -> None:
    for name in ("noise_gain_depths", "noise_gain", "dropout_depths", "dropout_rate"):
        v = getattr(p, name)
        try:
            object.__setattr__(p, name, tuple(float(x) for x in v))
        except (TypeError, ValueError):
            raise ParameterError(f"kinect_v1: {name} must be a list of numbers, got {v!r}") from None
    for knots, values, lo, hi in (("noise_gain_depths", "noise_gain", 0.0, np.inf),
                                  ("dropout_depths", "dropout_rate", 0.0, 1.0)):
        z, g = getattr(p, knots), getattr(p, values)
        if len(z) != len(g):
            raise ParameterError(f"kinect_v1: {knots} and {values} must have the same length, "
                                 f"got {len(z)} and {len(g)}")
        if any(b <= a for a, b in zip(z, z[1:])) or any(not np.isfinite(x) for x in z + g):
            raise ParameterError(f"kinect_v1: {knots} must be finite and ascending, got {list(z)}")
        if any(not lo <= x <= hi for x in g):
            raise ParameterError(f"kinect_v1: {values} must lie in [{lo:g}, {hi:g}], got {list(g)}")
    if not (np.isfinite(p.distortion_sd) and p.distortion_sd >= 0):
        raise ParameterError(f"kinect_v1: distortion_sd must be >= 0, got {p.distortion_sd}")
    if not (np.isfinite(p.distortion_length_px) and p.distortion_length_px >= 1):
        raise ParameterError(f"kinect_v1: distortion_length_px must be >= 1, got {p.distortion_length_px}")
    if p.dropout_cell_px < 1:
        raise ParameterError(f"kinect_v1: dropout_cell_px must be >= 1, got {p.dropout_cell_px}")
    _check_appearance(p)


def _check_appearance(p: KinectV1Params) -> None:
    feats = p.hole_features
    if isinstance(feats, str) or not all(isinstance(x, str) for x in feats):
        raise ParameterError(f"kinect_v1: hole_features must be a list of names, got {feats!r}")
    object.__setattr__(p, "hole_features", tuple(feats))
    bad = [x for x in p.hole_features if x not in HOLE_FEATURES]
    if bad or len(set(p.hole_features)) != len(p.hole_features):
        raise ParameterError(f"kinect_v1: hole_features must be distinct names from {', '.join(HOLE_FEATURES)}, "
                             f"got {list(p.hole_features)}")
    try:
        object.__setattr__(p, "hole_coef", tuple(float(x) for x in p.hole_coef))
    except (TypeError, ValueError):
        raise ParameterError(f"kinect_v1: hole_coef must be a list of numbers, got {p.hole_coef!r}") from None
    if p.hole_coef and len(p.hole_coef) != len(p.hole_features) + 1:
        raise ParameterError(f"kinect_v1: hole_coef needs {len(p.hole_features) + 1} numbers (an intercept and one "
                             f"per hole feature), got {len(p.hole_coef)}")
    if not p.hole_coef and p.hole_features:
        raise ParameterError("kinect_v1: hole_features given without hole_coef")
    if any(not np.isfinite(x) for x in p.hole_coef):
        raise ParameterError(f"kinect_v1: hole_coef must be finite, got {list(p.hole_coef)}")
    if not (np.isfinite(p.hole_noise) and 0.0 <= p.hole_noise <= 1.0):
        raise ParameterError(f"kinect_v1: hole_noise must lie in [0, 1], got {p.hole_noise}")
    if p.hole_cell_px < 1:
        raise ParameterError(f"kinect_v1: hole_cell_px must be >= 1, got {p.hole_cell_px}")
    if p.hole_map is not None:
        if not isinstance(p.hole_map, str):
            raise ParameterError(f"kinect_v1: hole_map must be a file name, got {p.hole_map!r}")
        load_hole_map(p.hole_map)  # refuses a missing or malformed map now, not in a render worker
    if "surface" in p.hole_features and p.hole_map is None:
        raise ParameterError("kinect_v1: hole feature 'surface' needs hole_map (a twin's hole map)")


def nguyen_axial_sigma(z_m, theta_rad=0.0):
    """Nguyen, Izadi & Lovell (2012) axial noise sigma_z(z, theta) in metres."""
    z = np.asarray(z_m, dtype=np.float64)
    th = np.asarray(theta_rad, dtype=np.float64)
    return 0.0012 + 0.0019 * (z - 0.4) ** 2 + 0.0001 / np.sqrt(z) * th**2 / (np.pi / 2 - th) ** 2


def khoshelham_sigma(z_m):
    """Khoshelham & Oude Elberink (2012) random depth error 1.425e-3 z^2 metres."""
    return 1.425e-3 * np.asarray(z_m, dtype=np.float64) ** 2


def shadow_width_px(fx: float, baseline_m: float, z_fg: float, z_bg: float) -> float:
    """Predicted IR shadow width next to a foreground edge, pixels."""
    return fx * baseline_m * (1.0 / z_fg - 1.0 / z_bg)


# ---------------------------------------------------------------- helpers

@functools.lru_cache(maxsize=8)
def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return u, v


@functools.lru_cache(maxsize=8)
def _pixel_grid2(h: int, w: int) -> np.ndarray:
    """(H, W, 2) float32 (u, v) per pixel, a map for cv2.remap."""
    u, v = _pixel_grid(h, w)
    return np.ascontiguousarray(np.stack([u, v], axis=-1))


@functools.lru_cache(maxsize=8)
def _mean_gain(cell: int) -> float:
    """Mean over positions of the std restoring factor of `upsample` (interior of the image)."""
    return float(upsample_gain(8 * cell, 8 * cell, cell)[cell:-cell, cell:-cell].mean())


@functools.lru_cache(maxsize=8)
def _rays(h: int, w: int, fx: float, fy: float, cx: float, cy: float):
    u, v = _pixel_grid(h, w)
    rx = (u - np.float32(cx)) / np.float32(fx)
    ry = (v - np.float32(cy)) / np.float32(fy)
    rnorm = np.sqrt(rx * rx + ry * ry + np.float32(1.0))
    return rx, ry, rnorm


def _slope(z: np.ndarray, axis: int) -> np.ndarray:
    """One-sided difference of smaller magnitude (does not straddle discontinuities or holes)."""
    if z.shape[axis] < 2:
        return np.zeros_like(z)
    d = np.diff(z, axis=axis)
    if axis == 1:
        a, b = d[:, :-1], d[:, 1:]
        inner = np.where(np.abs(a) < np.abs(b), a, b)
        return np.concatenate([d[:, :1], inner, d[:, -1:]], axis=1)
    a, b = d[:-1], d[1:]
    inner = np.where(np.abs(a) < np.abs(b), a, b)
    return np.concatenate([d[:1], inner, d[-1:]], axis=0)


def incidence_cos(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) float32 cos of the angle between the viewing ray and the surface normal.

    depth_m: (H, W) float32 metres, 0 = invalid (cos 0 there). For P = z (rx, ry, 1):
    n ~ (-z_u, -z_v, rx z_u + ry z_v + z/f) and n . r = z/f. Slopes are one-sided, so
    depth discontinuities do not count as grazing surfaces.
    """
    h, w = depth_m.shape
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    rx, ry, rnorm = _rays(h, w, fx, fy, cx, cy)
    z = depth_m.astype(np.float32, copy=False)
    zu = _slope(z, 1)
    zv = _slope(z, 0) * np.float32(fx / fy)
    zf = z / np.float32(fx)
    nz = rx * zu + ry * zv + zf
    nn = np.sqrt(zu * zu + zv * zv + nz * nz) * rnorm
    c = np.divide(zf, nn, out=np.zeros_like(zf), where=nn > 0)
    return np.clip(c, 0.0, 1.0)


def shadow_mask(depth_m: np.ndarray, fx: float, baseline_m: float) -> np.ndarray:
    """(H, W) bool: valid pixels the projector at +baseline_m (x) cannot see.

    Pixel u is shadowed when min over u' > u of (u' - d(u')) < u - d(u), d = fx b / z.
    Pixels with depth 0 never occlude (they have d = 0).
    """
    z = np.asarray(depth_m, dtype=np.float32)
    inv = np.divide(np.float32(1.0), z, out=np.zeros_like(z), where=z > 0)
    return _shadows_from_inv(inv, fx * baseline_m)


def _shadows_from_inv(inv: np.ndarray, fb: float) -> np.ndarray:
    h, w = inv.shape
    u, _ = _pixel_grid(h, w)
    p = u - np.float32(fb) * inv
    reach = int(np.ceil(fb * float(inv.max()))) + 2  # no occluder lies further right than this
    # m[:, u] = min(p[:, u : u + span]), the span doubling until it covers `reach`. In place:
    # m[u] is written before m[u + span] is, and is read no more in this step.
    m = p.copy()
    span = 1
    while span < reach and span < w:
        cv2.min(m[:, :-span], m[:, span:], dst=m[:, :-span])
        span *= 2
    out = np.zeros((h, w), dtype=bool)
    np.less(m[:, 1:], p[:, :-1] - np.float32(1e-3), out=out[:, :-1])
    out &= inv > 0
    return out


def _inverse_depth(z: np.ndarray) -> np.ndarray:
    """1 / z where z > 0, else 0; z: float32 >= 0 without NaN. The same bits as a masked divide
    (np.divide(..., where=z > 0)) at about half its cost: numpy's masked loops are not vectorised."""
    with np.errstate(divide="ignore", over="ignore"):  # z = 0 is masked below; a subnormal z gives inf, as before
        inv = np.divide(np.float32(1.0), z)
    np.copyto(inv, np.float32(0.0), where=z == 0)
    return inv


# ---------------------------------------------------------------- the core

def simulate(  # noqa: C901, PLR0915 (the effects in their documented order, each pinned by a test)
    depth_m: np.ndarray,
    K: np.ndarray,
    params: KinectV1Params,
    rng: np.random.Generator,
    material_flags: np.ndarray | None = None,
    rgb: np.ndarray | None = None,
    T_world_cam: np.ndarray | None = None,
) -> np.ndarray:
    """Kinect v1 depth from ideal depth.

    depth_m: (H, W) float metres along the optical axis, 0 = nothing hit.
    K: (3, 3) intrinsics of the depth camera, pixels.
    material_flags: (H, W) uint8 bitmask of FLAG_* or None.
    rgb: (H, W, 3) uint8 ideal colour of the depth camera's view, or None; only the appearance hole
    term reads it (and then only when its features include colour ones).
    T_world_cam: (4, 4) pose, or None; only the appearance term's ``surface`` feature reads it.
    Returns (H, W) float32 metres, 0 = invalid. Same rng state, same output.
    """
    z0 = np.asarray(depth_m)
    if z0.ndim != 2:
        raise ValueError(f"kinect_v1: depth must be (H, W), got shape {z0.shape}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"kinect_v1: K must be 3x3 with positive focal lengths, got {K.tolist()}")
    if material_flags is not None and np.shape(material_flags) != z0.shape:
        raise ValueError(
            f"kinect_v1: material_flags shape {np.shape(material_flags)} != depth shape {z0.shape}"
        )
    p = params
    h, w = z0.shape
    fx = float(K[0, 0])
    fb = fx * p.baseline_m  # image-geometry disparity (px) per inverse metre
    s = float(p.noise_scale)
    f32 = np.float32
    z = np.fmax(np.asarray(z0, dtype=np.float32), f32(0.0))  # NaN and <= 0: nothing hit
    if not np.isfinite(z.max(initial=0.0)):
        z[~np.isfinite(z)] = 0.0
    flags = None if material_flags is None else np.asarray(material_flags, dtype=np.uint8)
    if flags is not None and (not p.on("materials") or not flags.any()):
        flags = None  # nothing to mask: skip resampling the flags
    lateral = p.on("lateral") and s > 0 and p.lateral_sigma_px > 0
    noise = p.on("noise") and s > 0
    quant = p.on("quantisation")
    distort = p.distortion_sd > 0 and s > 0 and p.on("distortion")
    if not (lateral or noise or quant or distort or p.on("shadows") or p.on("window") or p.on("edges")):
        out = z  # only masks remain
        invalid = z <= 0
        cos_t = incidence_cos(z, K) if p.on("grazing") else None
    else:
        out = None
    c = p.noise_cell_px

    if out is None:
        # angle-dependent quantities on the coarse grid of the noise fields
        zc = z[::c, ::c]
        Kc = K.copy()
        Kc[:2] /= c
        cos_c = incidence_cos(zc, Kc)
        cos_t = upsample(cos_c, h, w, c) if p.on("grazing") else None
        theta = np.arccos(np.maximum(cos_c, f32(np.cos(np.radians(85.0)))))
        tan_like = theta / (f32(np.pi / 2) - theta)  # theta / (pi/2 - theta)

        inv = _inverse_depth(z)
        if lateral:  # shift where each pixel samples the scene
            sig = f32(s) * (f32(p.lateral_sigma_px) + f32(p.lateral_angle_coef) * tan_like)
            sig *= f32(_mean_gain(c))  # upsampling loses variance: restored on average
            shift = byte_normal(sig.shape + (2,), rng)
            shift[..., 0] *= sig
            shift[..., 1] *= sig
            mxy = upsample(shift, h, w, c)  # one 2-channel map for cv2.remap
            mxy += _pixel_grid2(h, w)
            inv = cv2.remap(inv, mxy, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
            if flags is not None:
                flags = cv2.remap(flags, mxy, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        valid = inv > 0
        invalid = ~valid
        if p.on("shadows"):
            invalid |= _shadows_from_inv(inv, fb)
        jump_inv = f32(p.edge_jump_px / fb)
        if p.on("window") and p.window_px > 1:
            med = cv2.medianBlur(inv, p.window_px)
            inv = np.where(np.abs(inv - med) > f32(0.5) * jump_inv, med, inv)
            valid = inv > 0
            invalid |= ~valid
        if p.on("edges"):
            k3 = np.ones((3, 3), np.uint8)
            mx3 = cv2.dilate(inv, k3)
            mn3 = cv2.erode(inv, k3)
            # a jump between valid pixels (windows that touch a hole are left to the hole)
            jump = (mx3 - mn3 > jump_inv) & (mn3 > 0)
            invalid |= jump
            if s > 0 and p.edge_ragged_prob > 0:
                ring = cv2.dilate(jump.view(np.uint8), k3).view(bool) & ~invalid
                idx = np.flatnonzero(ring)
                drop = rng.random(idx.size) < min(1.0, p.edge_ragged_prob * s)
                invalid.flat[idx[drop]] = True
        step_inv = 1.0 / (p.subpixel * p.ir_focal_px * p.baseline_m)
        if noise:  # Nguyen's sigma_z, as a standard deviation of inverse depth
            zz = np.where(zc > 0, zc, f32(1.0))
            sig_z = (f32(0.0012) + f32(0.0019) * (zz - f32(0.4)) ** 2
                     + f32(0.0001) / np.sqrt(zz) * tan_like * tan_like)
            z2 = zz * zz
            if quant:  # quantisation supplies step^2 / 12 of the measured variance
                q = z2 * f32(step_inv)
                sig_z = np.sqrt(np.maximum(sig_z * sig_z - q * q / f32(12.0), f32(0.0)))
            if p.noise_gain:
                sig_z *= np.interp(zz, p.noise_gain_depths, p.noise_gain).astype(np.float32)
            inv += correlated_normal((h, w), c, rng, f32(s) * sig_z / z2)
        if distort:
            inv += f32(s) * distortion_field((h, w), p, rng)
        if quant:
            inv = np.rint(inv * f32(1.0 / step_inv)) * f32(step_inv)
        valid = inv > 0
        invalid |= ~valid
        out = np.divide(f32(1.0), inv, out=np.zeros_like(inv), where=valid)

    if p.dropout_rate and max(p.dropout_rate) > 0 and s > 0 and p.on("dropout"):
        invalid |= dropout_mask(out, p, rng)
    if p.hole_coef and p.on("appearance"):
        invalid |= appearance_holes(z, K, rgb, p, rng, s, T_world_cam)
    if p.on("grazing"):
        invalid |= cos_t < f32(np.cos(np.radians(p.grazing_max_deg)))
    if p.on("range"):
        lo, hi = p.depth_range()
        invalid |= (out < f32(lo)) | (out > f32(hi))
    if p.on("materials") and flags is not None:
        invalid |= (flags & (FLAG_IR_ABSORBING | FLAG_SPECULAR)) != 0
    if p.on("right_columns") and p.right_columns > 0:
        invalid[:, max(0, w - p.right_columns):] = True
    return np.where(invalid, f32(0.0), out).astype(np.float32, copy=False)


def distortion_field(shape: tuple[int, int], params: KinectV1Params, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 smooth inverse-depth distortion (1/m), sd `distortion_sd`, correlation
    exp(-(lag / distortion_length_px)^2): the low-frequency, spatially correlated error of Kinect v1
    depth (Smisek et al. 2011, Herrera et al. 2012, Teichman et al. 2013), drawn per frame.

    White noise on a grid of step L/4 is blurred by a Gaussian of sigma L/2 (blurred white noise
    has correlation exp(-lag^2 / (4 sigma^2)) = exp(-(lag/L)^2)), scaled to the sd and upsampled
    bilinearly."""
    h, w = shape
    L = float(params.distortion_length_px)
    step = max(1, int(L // 4))
    sigma = L / 2.0 / step  # on the coarse grid
    pad = int(np.ceil(3 * sigma)) + 1
    ch, cw = -(-h // step) + 1, -(-w // step) + 1
    white = byte_normal((ch + 2 * pad, cw + 2 * pad), rng)
    k = cv2.getGaussianKernel(2 * pad + 1, sigma).astype(np.float32)
    field = cv2.sepFilter2D(white, -1, k, k, borderType=cv2.BORDER_REFLECT)[pad:-pad, pad:-pad]
    field *= np.float32(params.distortion_sd / float(np.sum(k * k)))  # sum(k^2)^2 is the variance left
    if step == 1:
        return field[:h, :w]
    big = cv2.resize(field, ((cw - 1) * step + 1, (ch - 1) * step + 1), interpolation=cv2.INTER_LINEAR)
    return big[:h, :w]


def appearance_holes(depth_m: np.ndarray, K: np.ndarray, rgb: np.ndarray | None, params: KinectV1Params,
                     rng: np.random.Generator, noise_scale: float = 1.0,
                     T_world_cam: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: the appearance term's holes, eta + hole_noise * g > 0 on pixels with a surface
    (simloc.sensors.hole_model). g is a unit Gaussian field correlated over `hole_cell_px` pixels,
    scaled by noise_scale as well (0: deterministic, no random draw)."""
    z = np.asarray(depth_m, np.float32)
    if rgb is not None and np.shape(rgb) != z.shape + (3,):
        raise ValueError(f"kinect_v1: rgb shape {np.shape(rgb)} != depth shape {z.shape} + (3,)")
    cos_t = incidence_cos(z, K) if "grazing" in params.hole_features else None
    surface = None
    if "surface" in params.hole_features:
        if T_world_cam is None:
            raise ValueError("kinect_v1: the hole feature 'surface' needs the frame's pose (T_world_cam)")
        surface = load_hole_map(params.hole_map).frequency(z, K, T_world_cam)
    shadow = shadow_mask(z, float(K[0, 0]), params.baseline_m) if "shadow" in params.hole_features else None
    eta = hole_index(hole_features(z, rgb, cos_t, params.hole_features, surface, shadow), params.hole_coef)
    amp = float(params.hole_noise) * float(noise_scale)
    if amp > 0:
        eta += np.float32(amp) * correlated_normal(z.shape, int(params.hole_cell_px), rng)
    return (eta > 0) & (z > 0)


def dropout_mask(depth_m: np.ndarray, params: KinectV1Params, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool: holes in blobs of about `dropout_cell_px`, each pixel lost with the chance
    `dropout_rate` interpolated at its depth (weak IR return at range and on dark surfaces).
    A correlated Gaussian field below the normal quantile of that chance."""
    from scipy.special import ndtri

    h, w = depth_m.shape
    pz = np.interp(depth_m, params.dropout_depths, params.dropout_rate).astype(np.float32)
    thr = ndtri(np.clip(pz, 1e-6, 1 - 1e-6)).astype(np.float32)
    g = correlated_normal((h, w), int(params.dropout_cell_px), rng)
    return (g < thr) & (pz > 0) & (depth_m > 0)


# ---------------------------------------------------------------- the sensor

def _split_params(kwargs: dict):
    depth_names = {f.name for f in fields(KinectV1Params)}
    color_names = {f.name for f in fields(ColorParams)} - {"off"}
    unknown = set(kwargs) - depth_names - color_names
    if unknown:
        raise ParameterError(
            f"kinect_v1: unknown parameter(s) {sorted(unknown)}; known: "
            f"{sorted(depth_names | color_names)}"
        )
    off = tuple(kwargs.get("off", ()) or ())
    if isinstance(kwargs.get("off"), str):
        off = tuple(x for x in kwargs["off"].split(",") if x)
    bad = [e for e in off if e not in DEPTH_EFFECTS and e not in COLOR_EFFECTS]
    if bad:
        raise ParameterError(
            f"kinect_v1: unknown effect(s) {bad}; depth effects: {', '.join(DEPTH_EFFECTS)}; "
            f"colour effects: {', '.join(COLOR_EFFECTS)}"
        )
    dp = KinectV1Params(**{k: v for k, v in kwargs.items() if k in depth_names and k != "off"},
                        off=tuple(e for e in off if e in DEPTH_EFFECTS))
    cp = ColorParams(**{k: v for k, v in kwargs.items() if k in color_names},
                     off=tuple(e for e in off if e in COLOR_EFFECTS))
    return dp, cp


@SENSORS.register("kinect_v1")
class KinectV1Sensor(SensorModel):
    """Microsoft Kinect v1: structured-light depth (`simulate`) and its RGB camera
    (`simloc.sensors.color_camera.simulate_color`). Parameters: the fields of KinectV1Params
    and ColorParams; `off` lists effects to switch off (depth and colour names)."""

    name = "kinect_v1"
    native_size = (640, 480)  # pixel sizes are on the physical 640x480 grid (simloc.sensors.scale)

    def __init__(self, **kwargs):
        self.depth_params, self.color_params = _split_params(kwargs)

    def params(self) -> dict:
        d = asdict(self.depth_params)
        c = asdict(self.color_params)
        d["off"] = list(self.depth_params.off) + list(self.color_params.off)
        c.pop("off")
        d.update(c)
        return d

    def needs_view_color(self) -> bool:
        """Whether `depth` reads the ideal colour of the depth camera's view (the appearance term's
        colour features)."""
        p = self.depth_params
        return bool(p.hole_coef) and p.on("appearance") and bool(set(p.hole_features) & set(COLOUR_FEATURES))

    def depth(self, depth_m: np.ndarray, ctx: FrameContext, rng: np.random.Generator) -> np.ndarray:
        p = self.depth_params
        rgb = None
        if self.needs_view_color():
            rgb = ctx.rgb
            if rgb is None and ctx.render_view is not None and ctx.T_world_cam is not None:
                rgb = ctx.render_view(ctx.T_world_cam, ctx.K_depth)[0]  # an unregistered rig: the depth view's colour
            if rgb is None:
                raise ParameterError("kinect_v1: the appearance hole term's colour features need the ideal colour "
                                     "of the depth camera's view, and this pipeline has none (switch it off with "
                                     "off=appearance)")
        return simulate(depth_m, ctx.K_depth, p, rng, ctx.material_flags, rgb, ctx.T_world_cam)

    def color(self, rgb: np.ndarray, ctx: FrameContext, rng: np.random.Generator) -> np.ndarray:
        return simulate_color(rgb, ctx, self.color_params, rng)


def with_effects_off(params: KinectV1Params, *effects: str) -> KinectV1Params:
    """A copy of `params` with `effects` switched off as well."""
    return replace(params, off=tuple(dict.fromkeys(params.off + tuple(effects))))

