"""The seven synthetic counterparts of Microsoft 7-Scenes, rendered together
(`simloc render --scene sim7 --out DIR` writes DIR/chess, DIR/fire, ... like the real dataset).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from simloc.errors import SimlocError
from simloc.render.job import render_dataset
from simloc.scene.library import resolve_scene

# folder name (as in the real dataset), shipped scene, frames of the real scene (sequences x 1000, stairs x 500)
SIM7 = (
    ("chess", "sim-chess", 6000),
    ("fire", "sim-fire", 4000),
    ("heads", "sim-heads", 2000),
    ("office", "sim-office", 10000),
    ("pumpkin", "sim-pumpkin", 6000),
    ("redkitchen", "sim-redkitchen", 12000),
    ("stairs", "sim-stairs", 3000),
)
SIM7_NAME = "sim7"
REAL_TOTAL = sum(n for _, _, n in SIM7)  # 43000 frames in the real 7-Scenes


def sim7_frames(total: int | None) -> dict[str, int | None]:
    """Frames per scene: the real counts, or `total` split in the real dataset's proportions."""
    if total is None:
        return {scene: None for _, scene, _ in SIM7}
    if total <= 0:
        raise SimlocError(f"--frames must be positive, got {total}")
    return {scene: max(1, int(total * n / REAL_TOTAL + 0.5)) for _, scene, n in SIM7}


def render_sim7(cfg) -> list[dict]:
    """Render the seven scenes with `cfg` (a RenderConfig with scene = "sim7") into cfg.out/<name>."""
    if cfg.trajectory:
        raise SimlocError("--trajectory cannot be combined with --scene sim7 (give one scene)")
    if cfg.sequences is not None or cfg.test_sequences is not None:
        raise SimlocError("--sequences/--test-sequences cannot be combined with --scene sim7: "
                          "each scene keeps the split of its real counterpart")
    if cfg.mesh_options:
        raise SimlocError("mesh options cannot be combined with --scene sim7")
    root = Path(cfg.out or Path("data") / SIM7_NAME)
    frames = sim7_frames(cfg.frames)
    if cfg.frames is not None:
        n_seq = {scene: resolve_scene(scene).sequences for _, scene, _ in SIM7}
        short = [scene for scene, f in frames.items() if f < n_seq[scene]]
        if short:
            need = max(math.ceil((n_seq[s] - 0.5) * REAL_TOTAL / n) for _, s, n in SIM7)
            raise SimlocError(f"--frames {cfg.frames} leaves {', '.join(short)} fewer frames than sequences; "
                              f"with --scene sim7 give --frames {need} or more")
    out = []
    for folder, scene, _ in SIM7:
        sub = dataclasses.replace(cfg, scene=scene, out=str(root / folder), frames=frames[scene])
        out.append({"scene": scene, **render_dataset(sub)})
    return out
