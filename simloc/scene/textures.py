"""Procedural textures: albedo images generated from a seed, evaluated on a grid of metric
surface coordinates. Nothing is downloaded.

Every generator has the signature `fn(s, t, color, params, rng) -> (H, W, 3) float32 in [0, 1]`
where `s`, `t` are (H, W) surface coordinates in metres. Generators are registered by name
in `TEXTURES`; a scene file names them in `[materials.X] texture = "wood"`.
"""

from __future__ import annotations

import cv2
import numpy as np

from simloc.format.registry import Registry

TEXTURES: Registry = Registry("texture")


def value_noise(s: np.ndarray, t: np.ndarray, scale: float, rng: np.random.Generator,
                octaves: int = 4, persistence: float = 0.5) -> np.ndarray:
    """Fractal value noise in [0, 1] over metric coordinates; `scale` is the largest feature (m)."""
    h, w = s.shape
    s0, s1 = float(s.min()), float(s.max())
    t0, t1 = float(t.min()), float(t.max())
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    cell = scale
    for _ in range(octaves):
        gw = max(2, int(np.ceil((s1 - s0) / cell)) + 2)
        gh = max(2, int(np.ceil((t1 - t0) / cell)) + 2)
        grid = rng.random((gh, gw)).astype(np.float32)
        # map surface coordinates to grid coordinates, sample bicubically
        mx = ((s - s0) / cell).astype(np.float32)
        my = ((t - t0) / cell).astype(np.float32)
        out += amp * cv2.remap(grid, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        total += amp
        amp *= persistence
        cell /= 2.0
    return np.clip(out / total, 0.0, 1.0)


def _shade(color, v: np.ndarray, contrast: float) -> np.ndarray:
    """Modulate an RGB colour by a [0,1] field: brightness (1 - contrast/2 .. 1 + contrast/2)."""
    c = np.asarray(color, np.float32).reshape(1, 1, 3)
    f = 1.0 + contrast * (v[..., None] - 0.5)
    return np.clip(c * f, 0.0, 1.0)


@TEXTURES.register("plain")
def plain(s, t, color, params, rng):
    """Nearly uniform paint: very low-contrast large-scale noise (texture-less patches)."""
    v = value_noise(s, t, params.get("scale", 0.8), rng, octaves=2)
    return _shade(color, v, params.get("contrast", 0.06))


@TEXTURES.register("noise")
def noise(s, t, color, params, rng):
    """Mottled surface (plaster, concrete, stone)."""
    v = value_noise(s, t, params.get("scale", 0.3), rng, octaves=5)
    return _shade(color, v, params.get("contrast", 0.5))


@TEXTURES.register("wood")
def wood(s, t, color, params, rng):
    """Planks along s with rings and grain; `plank` width in metres."""
    plank = params.get("plank", 0.15)
    idx = np.floor(t / plank)
    offs = (np.sin(idx * 12.9898) * 43758.5453) % 1.0
    grain = value_noise(s * 0.15, t, params.get("scale", 0.05), rng, octaves=3)
    rings = 0.5 + 0.5 * np.sin((t + grain * 0.08) * 2 * np.pi / params.get("ring", 0.02))
    v = 0.55 * rings + 0.45 * grain + 0.25 * (offs - 0.5)
    gap = (np.abs((t / plank) - np.round(t / plank)) * plank) < 0.002
    rgb = _shade(color, np.clip(v, 0, 1), params.get("contrast", 0.55))
    rgb[gap] *= 0.45
    return rgb


@TEXTURES.register("checker")
def checker(s, t, color, params, rng):
    """Two-colour checkerboard (chess boards); `square` in metres, `color2` the second colour."""
    sq = params.get("square", 0.05)
    a = (np.floor(s / sq) + np.floor(t / sq)) % 2 == 0
    c2 = np.asarray(params.get("color2", [0.1, 0.1, 0.1]), np.float32)
    rgb = np.where(a[..., None], np.asarray(color, np.float32), c2)
    return np.clip(rgb * (0.95 + 0.1 * value_noise(s, t, 0.2, rng, octaves=2))[..., None], 0, 1)


@TEXTURES.register("stripes")
def stripes(s, t, color, params, rng):
    """Regular stripes along s (a repetitive pattern); `period` in metres."""
    period = params.get("period", 0.1)
    v = (np.floor(s / period) % 2).astype(np.float32)
    return _shade(color, 0.25 + 0.5 * v, params.get("contrast", 0.5))


@TEXTURES.register("tiles")
def tiles(s, t, color, params, rng):
    """Square tiles with grout lines (kitchen walls, bathroom floors): repetitive."""
    size = params.get("size", 0.2)
    grout = params.get("grout", 0.006)
    fs = (s / size) % 1.0
    ft = (t / size) % 1.0
    line = (np.minimum(fs, 1 - fs) * size < grout / 2) | (np.minimum(ft, 1 - ft) * size < grout / 2)
    v = value_noise(s, t, size, rng, octaves=2)
    rgb = _shade(color, v, params.get("contrast", 0.12))
    rgb[line] = np.asarray(params.get("grout_color", [0.75, 0.75, 0.72]), np.float32)
    return rgb


@TEXTURES.register("brick")
def brick(s, t, color, params, rng):
    """Running-bond brick with mortar and per-brick tint."""
    bw, bh = params.get("width", 0.24), params.get("height", 0.075)
    row = np.floor(t / bh)
    ss = s + (row % 2) * bw / 2
    col = np.floor(ss / bw)
    tint = ((np.sin(row * 91.7 + col * 37.3) * 43758.5453) % 1.0).astype(np.float32)
    mortar = ((ss % bw) < 0.01) | ((t % bh) < 0.01)
    rgb = _shade(color, 0.3 + 0.5 * tint + 0.2 * value_noise(s, t, 0.05, rng, 3), 0.5)
    rgb[mortar] = np.asarray([0.7, 0.68, 0.64], np.float32)
    return rgb


@TEXTURES.register("fabric")
def fabric(s, t, color, params, rng):
    """Woven fabric: fine crossing threads plus soft large-scale variation."""
    p = params.get("thread", 0.004)
    weave = 0.5 + 0.25 * np.sin(2 * np.pi * s / p) * np.sin(2 * np.pi * t / p)
    v = 0.6 * weave + 0.4 * value_noise(s, t, 0.25, rng, 3)
    return _shade(color, v, params.get("contrast", 0.35))


@TEXTURES.register("marble")
def marble(s, t, color, params, rng):
    """Veined stone (counter tops)."""
    n = value_noise(s, t, params.get("scale", 0.4), rng, octaves=5)
    v = 0.5 + 0.5 * np.sin((s + t) * 8.0 + n * 12.0)
    return _shade(color, v ** 3, params.get("contrast", 0.6))


@TEXTURES.register("books")
def books(s, t, color, params, rng):
    """Rows of book spines of random widths and colours (distinct, non-repeating)."""
    h, w = s.shape
    s0, s1 = float(s.min()), float(s.max())
    edges = [s0]
    while edges[-1] < s1:
        edges.append(edges[-1] + rng.uniform(0.015, 0.05))
    edges = np.asarray(edges)
    cols = rng.uniform(0.1, 0.9, (len(edges), 3)).astype(np.float32)
    idx = np.clip(np.searchsorted(edges, s) - 1, 0, len(edges) - 1)
    rgb = cols[idx]
    band = np.abs(((t - t.min()) % 0.3) - 0.2) < 0.01  # title band on each spine
    rgb[band] = 1.0 - rgb[band]
    return rgb


@TEXTURES.register("picture")
def picture(s, t, color, params, rng):
    """A unique random 'painting': gradient sky, blobs and bars. Each seed gives a new picture."""
    h, w = s.shape
    u = (s - s.min()) / max(float(np.ptp(s)), 1e-6)
    v = (t - t.min()) / max(float(np.ptp(t)), 1e-6)
    c0, c1 = rng.uniform(0, 1, 3), rng.uniform(0, 1, 3)
    rgb = (c0[None, None] * (1 - v[..., None]) + c1[None, None] * v[..., None]).astype(np.float32)
    for _ in range(int(params.get("shapes", 12))):
        cx, cy, r = rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0.04, 0.25)
        col = rng.uniform(0, 1, 3).astype(np.float32)
        if rng.random() < 0.6:
            m = (u - cx) ** 2 + ((v - cy) * np.ptp(t) / max(np.ptp(s), 1e-6)) ** 2 < r * r
        else:
            m = (np.abs(u - cx) < r) & (np.abs(v - cy) < r * rng.uniform(0.2, 1.0))
        rgb[m] = col
    rgb *= (0.85 + 0.3 * value_noise(s, t, 0.05, rng, 3))[..., None]
    frame = (u < 0.03) | (u > 0.97) | (v < 0.03) | (v > 0.97)
    rgb[frame] = np.asarray(color, np.float32)
    return np.clip(rgb, 0, 1)


@TEXTURES.register("screen")
def screen(s, t, color, params, rng):
    """A monitor showing a desktop: dark background with bright window rectangles."""
    u = (s - s.min()) / max(float(np.ptp(s)), 1e-6)
    v = (t - t.min()) / max(float(np.ptp(t)), 1e-6)
    rgb = np.empty(s.shape + (3,), np.float32)
    rgb[:] = np.asarray(color, np.float32)
    for _ in range(int(params.get("windows", 4))):
        x0, y0 = rng.uniform(0, 0.7, 2)
        x1, y1 = x0 + rng.uniform(0.15, 0.5), y0 + rng.uniform(0.15, 0.5)
        m = (u > x0) & (u < x1) & (v > y0) & (v < y1)
        rgb[m] = rng.uniform(0.5, 1.0, 3)
        rgb[m & (v < y0 + 0.04)] = rng.uniform(0.1, 0.5, 3)
    return rgb


def generate(kind: str, s: np.ndarray, t: np.ndarray, color, params: dict,
             rng: np.random.Generator) -> np.ndarray:
    """Evaluate texture `kind` on surface coordinates; returns (H, W, 3) uint8 sRGB."""
    fn = TEXTURES.get(kind)
    rgb = fn(s.astype(np.float32), t.astype(np.float32), color, params, rng)
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
