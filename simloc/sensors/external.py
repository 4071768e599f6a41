"""Depth from outside the project: a folder of depth maps named like the frames, or a Python
callable, so monocular (or any other) depth estimators can be studied without this project
shipping model weights.

    --sensor external --sensor-param dir=/path/to/predictions
        reads <dir>/seq-XX/frame-XXXXXX.depth.png (uint16 mm; 0 and 65535 invalid) or .npy
        (float metres) for every frame;
    --sensor external --sensor-param fn=my_package.depth:predict
        calls predict(rgb, K) with rgb (H, W, 3) uint8 and K (3, 3), which returns (H, W) metres.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from simloc.errors import ParameterError, SimlocError
from simloc.format import frame_stem, read_depth_png, sequence_dir_name
from simloc.sensors.base import SENSORS, FrameContext, SensorModel


def load_callable(spec: str):
    """'package.module:function' -> the function."""
    if ":" not in spec:
        raise SimlocError(f"external sensor: fn must be 'module:function', got {spec!r}")
    mod_name, fn_name = spec.split(":", 1)
    try:
        mod = importlib.import_module(mod_name)
    except ImportError as e:
        raise SimlocError(f"external sensor: cannot import module {mod_name!r} ({e})") from None
    fn = getattr(mod, fn_name, None)
    if not callable(fn):
        raise SimlocError(f"external sensor: {mod_name!r} has no callable {fn_name!r}")
    return fn


@SENSORS.register("external")
class ExternalSensor(SensorModel):
    name = "external"

    def __init__(self, dir: str | None = None, fn: str | None = None, min_depth: float = 0.0,
                 max_depth: float = 1e9):
        if (dir is None) == (fn is None):
            raise ParameterError("external sensor: give exactly one of dir=FOLDER or fn=module:function")
        self.dir = Path(dir) if dir else None
        if self.dir is not None and not self.dir.is_dir():
            raise SimlocError(f"external sensor: depth folder {self.dir} does not exist")
        self.fn_spec = fn
        self.fn = load_callable(fn) if fn else None
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)

    def params(self) -> dict:
        return {"dir": str(self.dir) if self.dir else None, "fn": self.fn_spec,
                "min_depth": self.min_depth, "max_depth": self.max_depth}

    def depth(self, depth_m: np.ndarray, ctx: FrameContext, rng: np.random.Generator) -> np.ndarray:
        if self.dir is not None:
            if ctx.sequence is None or ctx.frame_index is None:
                raise SimlocError("external sensor: the frame's sequence and index are unknown")
            base = self.dir / sequence_dir_name(ctx.sequence) / frame_stem(ctx.frame_index)
            png, npy = base.with_name(base.name + ".depth.png"), base.with_name(base.name + ".npy")
            if png.is_file():
                d = read_depth_png(png)
            elif npy.is_file():
                d = np.load(npy).astype(np.float32)
            else:
                raise SimlocError(f"external sensor: no depth for this frame: {png} (or {npy.name})")
        else:
            rgb = ctx.rgb
            if rgb is None and ctx.render_view is not None:
                rgb = ctx.render_view(ctx.T_world_cam, ctx.K_depth)[0]
            if rgb is None:
                raise SimlocError("external sensor: no colour image available for the callable")
            d = np.asarray(self.fn(rgb, ctx.K_depth), dtype=np.float32)
        if d.shape != depth_m.shape:
            raise SimlocError(f"external sensor: depth of shape {d.shape}, expected {depth_m.shape}")
        d = np.where(np.isfinite(d) & (d >= self.min_depth) & (d <= self.max_depth), d, 0).astype(np.float32)
        return d
