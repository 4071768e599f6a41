"""Command-line options shared by `simloc render` and `simloc preview` for mesh-file scenes."""

from __future__ import annotations

from simloc.commands._options import number
from simloc.errors import SimlocError
from simloc.scene.meshes import CAMERA_MODES, UP_AXES


def add_mesh_arguments(p) -> None:
    g = p.add_argument_group("mesh-file scenes (--scene path/to/mesh.{obj,ply,glb,gltf,off,stl})")
    g.add_argument("--scale", type=number(0, 1e6, lo_open=True), default=None,
                   help="multiply the mesh's coordinates by this (file units -> metres; default 1)")
    g.add_argument("--up", choices=UP_AXES, default=None,
                   help="the file's up axis (default auto: y for glTF/GLB, z otherwise)")
    g.add_argument("--camera-mode", choices=CAMERA_MODES, default=None,
                   help="inside: walk through the mesh looking outwards (a room); outside: orbit it looking in "
                        "(an object); default auto (inside when the mesh is at least 1.5 m in every direction)")
    g.add_argument("--volume-min", type=number(-1e6, 1e6), nargs=3, metavar=("X", "Y", "Z"), default=None,
                   help="narrow the camera volume: its lower corner (world metres, after --scale/--up)")
    g.add_argument("--volume-max", type=number(-1e6, 1e6), nargs=3, metavar=("X", "Y", "Z"), default=None,
                   help="narrow the camera volume: its upper corner")
    g.add_argument("--look-at", type=number(-1e6, 1e6), nargs=3, action="append", metavar=("X", "Y", "Z"), default=None,
                   help="a look-at target (repeatable); default: outwards (inside) or the mesh's centre (outside)")
    g.add_argument("--clearance", type=number(0, 10, lo_open=True), default=None,
                   help="minimum camera distance from the mesh, metres (default 0.3)")


def mesh_options_from_args(args) -> dict:
    """The mesh options the user gave (only those), as keyword arguments of scene_from_mesh_file."""
    names = {"scale": "scale", "up": "up", "camera_mode": "camera", "volume_min": "volume_min",
             "volume_max": "volume_max", "look_at": "look_at", "clearance": "clearance"}
    opts = {dst: getattr(args, src) for src, dst in names.items() if getattr(args, src, None) is not None}
    if opts and not is_mesh_path(args.scene):
        flags = ", ".join("--" + src.replace("_", "-") for src, dst in names.items() if dst in opts)
        raise SimlocError(f"{flags}: only for mesh-file scenes, but --scene {args.scene!r} is not a mesh file "
                          f"(edit the scene file's [camera] section instead)")
    return opts


def is_mesh_path(scene: str) -> bool:
    from simloc.scene.library import MESH_SUFFIXES

    return scene.lower().endswith(MESH_SUFFIXES)
