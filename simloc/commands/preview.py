"""simloc preview: a contact sheet of a scene (RGB, depth, top view of the trajectories)."""

from __future__ import annotations

from pathlib import Path

from simloc.commands._options import SEED, integer
from simloc.commands._scene_args import add_mesh_arguments, mesh_options_from_args
from simloc.errors import SimlocError
from simloc.render.sim7 import SIM7, SIM7_NAME

NAME = "preview"
ORDER = 15
HELP = "contact sheet of a scene: a few RGB frames, their depth, the trajectories over the floor plan"
DESCRIPTION = (
    "Build a scene, plan its default sequences, render a few views at a reduced size and write one PNG: "
    "RGB frames, their ideal depth colour-mapped (black: outside the sensor range), and a top view of every "
    "sequence's trajectory over the scene's floor plan (dashed: test sequences)."
)


def add_arguments(p):
    p.add_argument("--scene", default="room",
                   help="shipped scene name, sim7 (one PNG per sim-* scene into the --out folder), "
                        ".toml scene file or mesh file")
    p.add_argument("--out", default=None, help="PNG to write (default: previews/<scene>.png; with sim7 a folder)")
    p.add_argument("--views", type=integer(1, 64), default=4, help="number of rendered views")
    p.add_argument("--width", type=integer(16, 4096), default=320, help="view width, px")
    p.add_argument("--height", type=integer(16, 4096), default=240, help="view height, px")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the trajectories (as simloc render --seed)")
    p.add_argument("--gl", choices=["osmesa", "egl"], default=None, help="headless GL platform")
    add_mesh_arguments(p)


def run(args) -> int:
    from simloc.render.preview import make_preview

    opts = mesh_options_from_args(args)
    if args.scene == SIM7_NAME:
        folder = Path(args.out or "previews")
        for _, scene, _ in SIM7:
            _report(make_preview(scene, folder / f"{scene}.png", views=args.views, width=args.width,
                                 height=args.height, seed=args.seed, gl=args.gl), folder / f"{scene}.png")
        return 0
    out = args.out
    if out is not None and Path(out).is_dir():
        raise SimlocError(f"--out {out}: is a folder; give the PNG file to write")
    if out is not None and Path(out).parent.exists() and not Path(out).parent.is_dir():
        raise SimlocError(f"--out {out}: {Path(out).parent} is not a folder")
    if out is None:
        from simloc.scene.library import resolve_scene

        out = str(Path("previews") / f"{resolve_scene(args.scene, **opts).name}.png")
    st = make_preview(args.scene, out, views=args.views, width=args.width, height=args.height, seed=args.seed,
                      gl=args.gl, mesh_options=opts)
    _report(st, out)
    return 0


def _report(st, out) -> None:
    valid = ", ".join(f"{100 * v:.0f}%" for v in st.valid)
    n = len(st.views)
    print(f"wrote {out}: {n} view{'' if n == 1 else 's'} of {st.scene} (depth in range: {valid}); "
          f"{st.sequences} sequences, min clearance {st.min_clearance:.2f} m")
    for note in st.notes:
        print(f"note: {note}")
