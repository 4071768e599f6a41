"""Calibration of the Kinect v1 model against real Kinect v1 frames (TUM RGB-D, NYU Depth v2).

For each real frame we rebuild the view's geometry from the frame itself (holes filled with the
farther neighbour, quantisation and noise removed by an edge-preserving filter in disparity),
run the model on that geometry, and measure the same statistics on the real and the simulated
frame: quantisation step against depth, invalid-pixel fraction, holes near depth edges, and
noise on planar patches.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from simloc.format import DatasetFormatError
from simloc.sensors.kinect_v1 import KinectV1Params, khoshelham_sigma, nguyen_axial_sigma, simulate

STEP_DEPTHS = (1.5, 2.0, 2.6, 3.2)
NOISE_BINS = ((1.0, 1.5), (1.5, 2.0), (2.0, 2.5), (2.5, 3.0), (3.0, 4.0))


# ---------------------------------------------------------------- real frames

def read_tum_depth(path: str | Path, depth_scale: float = 5000.0) -> np.ndarray:
    """TUM RGB-D depth PNG: uint16, metres = value / 5000 (`depth_scale`), 0 = invalid.
    Returns (H, W) float32 metres, 0 = invalid."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetFormatError(f"{path}: not a 16-bit single-channel depth PNG")
    return (raw.astype(np.float32) / np.float32(depth_scale)) * (raw > 0)


def read_nyu_raw_depth(path: str | Path) -> np.ndarray:
    """NYU Depth v2 raw disparity PGM. The header says maxval 65535 but the samples are
    little-endian; raw 2047 = invalid; metres = 351.3 / (1092.5 - raw). Returns float32 metres."""
    data = Path(path).read_bytes()
    tokens, pos = [], 0
    while len(tokens) < 4:  # magic, width, height, maxval (comments are not used by these files)
        while data[pos:pos + 1].isspace():
            pos += 1
        end = pos
        while not data[end:end + 1].isspace():
            end += 1
        tokens.append(data[pos:end])
        pos = end
    pos += 1  # the single whitespace byte after maxval
    if tokens[0] != b"P5":
        raise DatasetFormatError(f"{path}: not a binary PGM (magic {tokens[0]!r})")
    w, h = int(tokens[1]), int(tokens[2])
    raw = np.frombuffer(data, dtype="<u2", count=w * h, offset=pos).reshape(h, w)
    z = np.float32(351.3) / (np.float32(1092.5) - raw.astype(np.float32))
    return np.where((raw < 2047) & (z > 0), z, np.float32(0.0)).astype(np.float32)


@dataclass
class RealFrame:
    name: str
    depth_m: np.ndarray
    K: np.ndarray
    note: str = ""


K_TUM = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])  # TUM RGB-D default intrinsics
K_NYU = np.array([[582.62, 0, 313.04], [0, 582.69, 238.44], [0, 0, 1]])  # NYU Depth v2 raw depth camera
# File names that a folder argument is searched for (in it and in its direct subfolders).
KNOWN_FRAMES = {"TUM_depth.png": "TUM", "NYU_depth.pgm": "NYU"}
EXAMPLE_FRAMES = "tests/data/tum-kinect-v1"  # the committed TUM RGB-D frame (CC BY 4.0)


def find_real_frames(paths) -> list[Path]:
    """The depth files among `paths`: a file is taken as it is; a folder contributes the
    TUM_depth.png / NYU_depth.pgm inside it or in its direct subfolders (so a folder holding
    tum-kinect-v1/ and nyu-kinect-v1/ gives both). Raises FileNotFoundError when nothing is found."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_file():
            found.append(p)
        elif p.is_dir():
            hits = [p / n for n in KNOWN_FRAMES if (p / n).is_file()]
            subdirs = sorted(q for q in p.iterdir() if q.is_dir())  # TUM before NYU, as KNOWN_FRAMES
            hits += [q / n for n in KNOWN_FRAMES for q in subdirs if (q / n).is_file()]
            if not hits:
                raise FileNotFoundError(f"{p}: no real Kinect v1 depth frame in it "
                                        f"(looked for {', '.join(KNOWN_FRAMES)} in it and its subfolders)")
            found += hits
        else:
            raise FileNotFoundError(f"{p}: no such file or folder")
    if not found:
        raise FileNotFoundError("no real Kinect v1 frames given: pass depth files or folders, "
                                f"e.g. `simloc calibrate {EXAMPLE_FRAMES}`")
    return found


def load_real_frames(paths, K: np.ndarray | None = None, depth_scale: float = 5000.0) -> list[RealFrame]:
    """Read real Kinect v1 depth frames: a `.pgm` as NYU Depth v2 raw disparity, a `.png` as
    uint16 depth in units of 1/`depth_scale` m (TUM RGB-D: 5000). `K` (3x3) overrides the
    intrinsics, which default to TUM's (PNG) or NYU's raw depth camera (PGM)."""
    frames: list[RealFrame] = []
    for path in find_real_frames(paths):
        suffix = path.suffix.lower()
        if suffix == ".pgm":
            depth, K_default, note = read_nyu_raw_depth(path), K_NYU, "raw"
        elif suffix == ".png":
            depth, K_default = read_tum_depth(path, depth_scale), K_TUM
            note = "registered to colour" if path.name == "TUM_depth.png" else ""
        else:
            raise DatasetFormatError(f"{path}: expected a depth .png (uint16) or an NYU raw .pgm, got {suffix!r}")
        name = KNOWN_FRAMES.get(path.name, path.stem)
        if any(f.name == name for f in frames):
            name = f"{name}-{len(frames) + 1}"
        frames.append(RealFrame(name, depth, np.asarray(K if K is not None else K_default, float), note))
    return frames


# ---------------------------------------------------------------- comparable view

def geometry_from_real(depth_m: np.ndarray, iterations: int = 3) -> np.ndarray:
    """An ideal depth map of the real view: holes take the farther neighbour (what IR shadows
    hide is background), then quantisation and noise are smoothed away in disparity by a
    bilateral filter that keeps depth edges. (H, W) float32 metres, no holes."""
    inv = np.divide(np.float32(1.0), depth_m, out=np.zeros_like(depth_m), where=depth_m > 0)
    hole = inv <= 0
    big = np.float32(1e6)
    inv = np.where(hole, big, inv).astype(np.float32)
    k = np.ones((3, 3), np.uint8)
    for _ in range(2000):
        if not hole.any():
            break
        er = cv2.erode(inv, k)  # the farthest (smallest inverse depth) neighbour
        fill = hole & (er < big)
        inv[fill] = er[fill]
        hole &= ~fill
    for _ in range(iterations):
        inv = cv2.bilateralFilter(inv, 9, 0.008, 4.0)
    return (np.float32(1.0) / inv).astype(np.float32)


# ---------------------------------------------------------------- statistics

def quantisation_step(depth_m: np.ndarray, z: float, half_width: float = 0.1) -> float:
    """Median spacing between neighbouring distinct valid depths within z +- half_width, metres."""
    vals = np.unique(depth_m[(depth_m > z - half_width) & (depth_m < z + half_width)])
    if vals.size < 3:
        return float("nan")
    return float(np.median(np.diff(vals)))


def edge_band(geometry_m: np.ndarray, jump_rel: float = 0.05, radius: int = 4) -> np.ndarray:
    """Pixels within `radius` px of a depth edge (a neighbour jump above jump_rel * depth)."""
    g = geometry_m
    jump = np.zeros(g.shape, bool)
    dx = np.abs(np.diff(g, axis=1)) > jump_rel * g[:, 1:]
    dy = np.abs(np.diff(g, axis=0)) > jump_rel * g[1:]
    jump[:, 1:] |= dx
    jump[:, :-1] |= dx
    jump[1:] |= dy
    jump[:-1] |= dy
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(jump.view(np.uint8), k).view(bool)


def planar_patch_noise(depth_m: np.ndarray, geometry_m: np.ndarray, K: np.ndarray,
                       patch: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Residual std (m) of a plane fit per fully valid patch on planar geometry; with its depth.

    A patch counts when all its pixels are valid and the plane fit of the rebuilt geometry
    leaves under 1 mm (it is planar and not on an edge).
    """
    h, w = depth_m.shape
    hh, ww = h // patch * patch, w // patch * patch

    def blocks(a):
        return a[:hh, :ww].reshape(hh // patch, patch, ww // patch, patch).swapaxes(1, 2).reshape(-1, patch * patch)

    v, u = np.mgrid[0:patch, 0:patch]
    A = np.stack([u.ravel(), v.ravel(), np.ones(patch * patch)], 1).astype(np.float64)
    P = A @ np.linalg.pinv(A)  # projection onto planes in (u, v)
    d, g = blocks(depth_m).astype(np.float64), blocks(geometry_m).astype(np.float64)
    full = (d > 0).all(axis=1)
    rd = d - d @ P.T
    rg = g - g @ P.T
    sd = rd.std(axis=1) * np.sqrt(patch * patch / (patch * patch - 3))
    sg = rg.std(axis=1)
    ok = full & (sg < 1e-3)
    return sd[ok], d[ok].mean(axis=1)


@dataclass
class FrameStats:
    steps_mm: dict = field(default_factory=dict)  # depth -> step, mm
    invalid_fraction: float = 0.0
    invalid_interior: float = 0.0  # inside a 40-px margin (TUM's registration leaves the margins empty)
    edge_hole_fraction: float = 0.0
    noise_mm: dict = field(default_factory=dict)  # "lo-hi" -> median planar residual std, mm


def measure(depth_m: np.ndarray, geometry_m: np.ndarray, K: np.ndarray) -> FrameStats:
    s = FrameStats()
    for z in STEP_DEPTHS:
        s.steps_mm[z] = quantisation_step(depth_m, z) * 1e3
    s.invalid_fraction = float((depth_m <= 0).mean())
    s.invalid_interior = float((depth_m[40:-40, 40:-40] <= 0).mean())
    band = edge_band(geometry_m)
    s.edge_hole_fraction = float((depth_m[band] <= 0).mean()) if band.any() else float("nan")
    res, zs = planar_patch_noise(depth_m, geometry_m, K)
    for lo, hi in NOISE_BINS:
        sel = (zs >= lo) & (zs < hi)
        s.noise_mm[f"{lo:g}-{hi:g}"] = float(np.median(res[sel]) * 1e3) if sel.sum() >= 5 else float("nan")
    return s


@dataclass
class Comparison:
    name: str
    real: FrameStats
    sim: FrameStats
    real_depth: np.ndarray
    sim_depth: np.ndarray
    geometry: np.ndarray


def calibrate(realdata, seed: int = 0, params: KinectV1Params | None = None,
              K: np.ndarray | None = None, depth_scale: float = 5000.0) -> list[Comparison]:
    """Measure every real frame and the model on its rebuilt geometry.

    `realdata`: depth files or folders (see `find_real_frames`), or a list of them; `K` and
    `depth_scale` as in `load_real_frames`.

    The model runs with right_columns off (a 7-Scenes trait, not the sensor's) and the full
    working range of the real frames (they hold depth beyond 4 m); the simulated depth is rounded
    to millimetres, as simloc's depth PNGs store it.
    """
    if params is None:
        params = KinectV1Params(max_depth=10.0, off=("right_columns",))
    out = []
    for i, f in enumerate(load_real_frames(realdata, K, depth_scale)):
        geo = geometry_from_real(f.depth_m)
        sim = simulate(geo, f.K, params, np.random.default_rng([seed, i]))
        sim = np.rint(sim * 1000.0).astype(np.float32) / np.float32(1000.0)
        out.append(Comparison(f.name, measure(f.depth_m, geo, f.K), measure(sim, geo, f.K),
                              f.depth_m, sim, geo))
    return out


# ---------------------------------------------------------------- report

def _fmt(x: float, nd: int = 1) -> str:
    return "-" if not np.isfinite(x) else f"{x:.{nd}f}"


def table_markdown(comps: list[Comparison]) -> str:
    head = "| statistic | " + " | ".join(f"{c.name} real | {c.name} sim" for c in comps) + " | published |"
    sep = "|---" * (2 + 2 * len(comps)) + "|"
    rows = [head, sep]
    for z in STEP_DEPTHS:
        cells = []
        for c in comps:
            cells += [_fmt(c.real.steps_mm[z]), _fmt(c.sim.steps_mm[z])]
        rows.append(f"| quantisation step at {z:g} m (mm) | " + " | ".join(cells)
                    + f" | {2.85 * z * z:.1f} |")
    cells = []
    for c in comps:
        cells += [_fmt(100 * c.real.invalid_fraction), _fmt(100 * c.sim.invalid_fraction)]
    rows.append("| invalid pixels (%) | " + " | ".join(cells) + " | - |")
    cells = []
    for c in comps:
        cells += [_fmt(100 * c.real.invalid_interior), _fmt(100 * c.sim.invalid_interior)]
    rows.append("| invalid pixels inside a 40-px margin (%) | " + " | ".join(cells) + " | - |")
    cells = []
    for c in comps:
        cells += [_fmt(100 * c.real.edge_hole_fraction), _fmt(100 * c.sim.edge_hole_fraction)]
    rows.append("| holes within 4 px of depth edges (%) | " + " | ".join(cells) + " | - |")
    for lo, hi in NOISE_BINS:
        key = f"{lo:g}-{hi:g}"
        cells = []
        for c in comps:
            cells += [_fmt(c.real.noise_mm[key]), _fmt(c.sim.noise_mm[key])]
        zm = 0.5 * (lo + hi)
        rows.append(f"| planar-patch noise {key} m (mm) | " + " | ".join(cells)
                    + f" | {1e3 * nguyen_axial_sigma(zm):.1f} (Nguyen), "
                      f"{1e3 * khoshelham_sigma(zm):.1f} (Khoshelham) |")
    return "\n".join(rows)


def step_errors(comps: list[Comparison]) -> dict:
    """Relative error of the simulated step against the real one, per frame and depth."""
    return {c.name: {z: (c.sim.steps_mm[z] - c.real.steps_mm[z]) / c.real.steps_mm[z]
                     for z in STEP_DEPTHS if np.isfinite(c.real.steps_mm[z])} for c in comps}


def figure(comps: list[Comparison], path: str | Path) -> None:
    """Real vs simulated depth crops and histograms (depth levels near 2.6 m, planar noise)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(comps)
    fig, axes = plt.subplots(n, 4, figsize=(13, 3.0 * n), dpi=72)
    axes = np.atleast_2d(axes)
    cmap = plt.get_cmap("turbo").with_extremes(bad="white")
    for r, c in enumerate(comps):
        h, w = c.real_depth.shape
        crop = (slice(h // 4, h // 4 + 200), slice(w // 4, w // 4 + 260))
        lo, hi = np.percentile(c.geometry[crop], [2, 98])
        for j, (img, title) in enumerate(((c.real_depth, "real"), (c.sim_depth, "simulated"))):
            ax = axes[r, j]
            ax.imshow(np.where(img[crop] > 0, img[crop], np.nan), cmap=cmap, vmin=lo, vmax=hi)
            ax.set_title(f"{c.name} {title} (holes white)", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
        ax = axes[r, 2]
        bins = np.arange(2.45, 2.75, 0.0005)
        for img, lab, col in ((c.real_depth, "real", "k"), (c.sim_depth, "sim", "tab:red")):
            v = img[(img > 2.45) & (img < 2.75)]
            ax.hist(v, bins=bins, histtype="step", color=col, label=lab, density=True)
        ax.set_title("depth values 2.45-2.75 m (levels)", fontsize=9)
        ax.set_xlabel("m", fontsize=8)
        ax.legend(fontsize=8)
        ax = axes[r, 3]
        for img, lab, col in ((c.real_depth, "real", "k"), (c.sim_depth, "sim", "tab:red")):
            res, zs = planar_patch_noise(img, c.geometry, None)
            sel = (zs > 1.0) & (zs < 4.0)
            ax.scatter(zs[sel], 1e3 * res[sel], s=3, c=col, alpha=0.4, label=lab)
        zz = np.linspace(1.0, 4.0, 50)
        ax.plot(zz, 1e3 * nguyen_axial_sigma(zz), "b--", lw=1, label="Nguyen")
        ax.set_ylim(0, 40)
        ax.set_title("planar-patch residual std", fontsize=9)
        ax.set_xlabel("depth (m)", fontsize=8)
        ax.set_ylabel("mm", fontsize=8)
        ax.legend(fontsize=7, markerscale=3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
