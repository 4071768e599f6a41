"""Scene previews: a contact sheet of a few rendered views (RGB and colour-mapped depth) beside
a top view of the planned trajectories over the scene's floor plan, to look at a scene before
rendering thousands of frames (`simloc preview`).

Renders in this process through `simloc.render.renderer.Renderer` (never import torch here).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simloc.errors import SimlocError
from simloc.render.job import test_sequence_ids
from simloc.render.trajectory import plan_sequence
from simloc.scene.build import build_scene
from simloc.scene.library import resolve_scene
from simloc.scene.tour import TourPlanningError


@dataclass
class PreviewStats:
    """What the preview measured. valid: per view, the fraction of pixels with depth in
    [min_depth, max_depth]; hit: the fraction that hit any geometry; min_clearance: metres,
    the smallest distance from geometry along all planned trajectories."""

    scene: str
    views: list = field(default_factory=list)  # (sequence, frame)
    valid: list = field(default_factory=list)
    hit: list = field(default_factory=list)
    min_clearance: float = 0.0
    sequences: int = 0
    frames_per_sequence: int = 0
    notes: list = field(default_factory=list)  # why the preview deviates from what render would do


def plan_all(built, seed: int = 0, frames_per_sequence: int | None = None) -> list[np.ndarray]:
    """Every default sequence of a built scene: list of (n, 4, 4) T_world_cam."""
    spec = built.spec
    n = spec.sequences
    f = frames_per_sequence or spec.frames_per_sequence
    return [plan_sequence(built, k, n, f, seed) for k in range(n)]


def pick_views(trajectories: list[np.ndarray], views: int) -> list[tuple[int, int]]:
    """(sequence index, frame index) pairs, round-robin over sequences, spread over time."""
    out = []
    for v in range(views):
        s = v % len(trajectories)
        frac = 0.1 + 0.8 * ((v * 0.618034) % 1.0)
        out.append((s, int(frac * (len(trajectories[s]) - 1))))
    return out


def floor_plan(built, z_band=(0.05, 2.0)) -> tuple[np.ndarray, tuple]:
    """Top-view occupancy (fraction of occupied voxels in a height band) and its xy extent."""
    fs = built.free
    z = fs.origin[2] + np.arange(fs.clearance.shape[2]) * fs.pitch
    sel = (z >= z_band[0]) & (z <= z_band[1])
    if not sel.any():
        sel[:] = True
    occ = (fs.clearance[:, :, sel] <= 0).mean(axis=2)
    x0, y0 = fs.origin[:2] - fs.pitch / 2
    x1 = x0 + fs.pitch * fs.clearance.shape[0]
    y1 = y0 + fs.pitch * fs.clearance.shape[1]
    return occ, (x0, x1, y0, y1)


def render_views(built, trajectories, views, width: int, height: int, gl: str | None = None):
    """RGB (H, W, 3) uint8 and ideal depth (H, W) float32 metres of each (sequence, frame) view."""
    from simloc.render.renderer import Renderer

    f = 585.0 * width / 640.0
    K = np.array([[f, 0, width / 2.0], [0, f, height / 2.0], [0, 0, 1.0]])
    r = Renderer(built.geometry, width, height, gl=gl)
    try:
        out = []
        for s, i in views:
            rgb, depth, _ = r.render(trajectories[s][i], K)
            out.append((rgb, depth))
        return out
    finally:
        r.close()


def make_preview(scene: str, out: str | Path | None = None, views: int = 4, width: int = 320, height: int = 240,
                 seed: int = 0, min_depth: float = 0.8, max_depth: float = 4.0, gl: str | None = None,
                 mesh_options: dict | None = None, frames_per_sequence: int | None = None) -> PreviewStats:
    """Build `scene`, plan its default sequences, render `views` views and write a PNG contact sheet
    to `out` (None: no figure, statistics only)."""
    if views < 1:
        raise SimlocError(f"--views must be at least 1, got {views}")
    if width < 16 or height < 16:
        raise SimlocError(f"--width/--height must be at least 16 px, got {width}x{height}")
    notes = []
    opts = dict(mesh_options or {})
    try:
        spec = resolve_scene(scene, **opts)
    except TourPlanningError as e:  # preview anyway, at the clearance the scene allows, and say so
        opts["clearance"] = max(0.9 * e.allowed, 0.02)
        notes.append(f"{e}; previewed with --clearance {opts['clearance']:.2f}")
        spec = resolve_scene(scene, **opts)
    built = build_scene(spec, texel_scale=0.5)
    try:
        trajs = plan_all(built, seed, frames_per_sequence)
    except SimlocError as e:  # render would refuse these trajectories; show them all the same
        notes.append(f"{e}; previewed without keeping the clearance")
        built.spec.camera.clearance = 0.0
        trajs = plan_all(built, seed, frames_per_sequence)
    chosen = pick_views(trajs, views)
    shots = render_views(built, trajs, chosen, width, height, gl)
    stats = PreviewStats(scene=spec.name, views=[(s + 1, i) for s, i in chosen], sequences=len(trajs),
                         frames_per_sequence=len(trajs[0]), notes=notes)
    for _rgb, d in shots:
        stats.hit.append(float((d > 0).mean()))
        stats.valid.append(float(((d >= min_depth) & (d <= max_depth)).mean()))
    stats.min_clearance = float(min(built.free.clearance_at(T[:, :3, 3]).min() for T in trajs))
    if out is not None:
        _draw(built, trajs, chosen, shots, stats, Path(out), min_depth, max_depth)
    return stats


def _test_ids(spec) -> set[int]:
    ids = getattr(spec, "test_ids", None)
    return set(ids) if ids else set(test_sequence_ids(spec.sequences, spec.test_sequences))


def _draw(built, trajs, chosen, shots, stats: PreviewStats, out: Path, dmin: float, dmax: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = built.spec
    n = len(shots)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig = plt.figure(figsize=(3.0 * cols + 5.0, 4.6 * rows + 0.6), dpi=100)
    gs = fig.add_gridspec(2 * rows, cols + 2, width_ratios=[1] * cols + [0.06, 1.7], wspace=0.3)
    cmap = plt.get_cmap("turbo").with_extremes(under="black")
    for k, ((rgb, depth), (s, i)) in enumerate(zip(shots, chosen)):
        r, c = divmod(k, cols)
        ax = fig.add_subplot(gs[2 * r, c])
        ax.imshow(rgb)
        ax.set_title(f"{k + 1}: seq-{s + 1:02d} frame {i}", fontsize=9)
        ax.axis("off")
        ax = fig.add_subplot(gs[2 * r + 1, c])
        shown = np.where((depth >= dmin) & (depth <= dmax), depth, -1.0)
        im = ax.imshow(shown, cmap=cmap, vmin=0.0, vmax=dmax)
        ax.set_title(f"depth: {100 * stats.valid[k]:.0f}% in {dmin:g}-{dmax:g} m", fontsize=9)
        ax.axis("off")
    cb = fig.colorbar(im, cax=fig.add_subplot(gs[1, cols]))
    cb.set_label("depth (m)", fontsize=8)
    ax = fig.add_subplot(gs[:, cols + 1])
    occ, ext = floor_plan(built)
    ax.imshow(occ.T, origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=1.2, interpolation="nearest")
    for _name, fp in built.footprints:
        if fp is not None:
            ax.add_patch(plt.Polygon(fp, closed=True, fill=False, lw=0.6, color="0.35"))
    test = _test_ids(spec)
    for s, T in enumerate(trajs):
        p = T[:, :3, 3]
        is_test = (s + 1) in test
        ax.plot(p[:, 0], p[:, 1], lw=1.0, ls="--" if is_test else "-", color=plt.get_cmap("tab10")(s % 10),
                label=f"seq-{s + 1:02d} ({'test' if is_test else 'train'})")
    for k, (s, i) in enumerate(chosen):
        T = trajs[s][i]
        p, z = T[:3, 3], T[:3, 2]
        ax.annotate("", xy=(p[0] + 0.35 * z[0], p[1] + 0.35 * z[1]), xytext=(p[0], p[1]),
                    arrowprops=dict(arrowstyle="->", color="red", lw=1.2))
        ax.text(p[0], p[1], str(k + 1), color="red", fontsize=9, ha="right", va="top", weight="bold")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"top view: {stats.sequences} sequences x {stats.frames_per_sequence} frames\n"
                 f"(grey: occupied; min clearance {stats.min_clearance:.2f} m)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)
    fig.suptitle(f"{spec.name}: {spec.description}", fontsize=11)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight", dpi=80)
    plt.close(fig)
