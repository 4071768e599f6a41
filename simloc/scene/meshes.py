"""Mesh files as scenes: loading whatever trimesh reads (OBJ, PLY, GLB/glTF, OFF, STL) with its
vertex colours or textures, and planning a camera volume automatically from its bounds and
occupancy.

`load_mesh_parts(obj)` turns a `type = "mesh"` object of a scene file into `Part`s (object frame)
whose own appearance, when the file has one, travels in `Part.appearance` to the scene builder's
texture atlas. `scene_from_mesh_file(path, ...)` wraps a lone mesh file into a `SceneSpec`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy import ndimage

from simloc.errors import SimlocError
from simloc.format.validate import check_shape
from simloc.scene.extent import check_scene_extent
from simloc.scene.shapes import Part, Solid
from simloc.scene.spec import CameraSpec, LightSpec, MaterialSpec, ObjectSpec, SceneSpec, object_transform
from simloc.scene.tour import TourPlanningError, plan_tour

MESH_MATERIAL = "mesh_default"  # procedural material of mesh files that bring no colours
CAMERA_MODES = ("auto", "inside", "outside")
UP_AXES = ("auto", "z", "y")
MAX_IMAGE_SIDE = 1024  # texels; larger textures are downscaled into the atlas
TWIN_FORMAT = "simloc-twin"  # TWIN.json's "format": the mesh is a digital twin (simloc reconstruct)
TWIN_PLY_COMMENT = b"comment simloc-twin: written by simloc reconstruct; its TWIN.json lies beside it"
TWIN_SHAPE = {"world_frame": str, "source": {"data": str, "split?": str}, "bounds?": [[float]]}


class MeshFileError(SimlocError):
    """A mesh file cannot be read, or holds no triangles."""


@dataclass
class Appearance:
    """A mesh's own colours, in one of two forms (per face corner, for the unshared render mesh).

    corner_colors: (F, 3, 3) float32 sRGB in [0, 1], or None;
    corner_uv: (F, 3, 2) float32 texture coordinates (u right, v up), with image (H, W, 3) uint8.
    """

    corner_colors: np.ndarray | None = None
    corner_uv: np.ndarray | None = None
    image: np.ndarray | None = None


@dataclass
class MeshOptions:
    """How a lone mesh file becomes a scene (`simloc render --scene mesh.glb` options)."""

    scale: float = 1.0  # multiplies the file's coordinates (file units -> metres)
    up: str = "auto"  # the file's up axis: z, y, or auto (y for glTF/GLB, z otherwise)
    camera: str = "auto"  # inside (a room: look outwards), outside (an object: orbit, look in), auto
    volume_min: tuple | None = None  # narrow the camera volume (world metres, after scale/up)
    volume_max: tuple | None = None
    look_at: list | None = None  # look-at targets (world metres)
    clearance: float = 0.3


# ---------------------------------------------------------------- loading


def _image_of(material) -> np.ndarray | None:
    img = getattr(material, "baseColorTexture", None)
    if img is None:
        img = getattr(material, "image", None)
    if img is None:
        return None
    arr = np.asarray(img.convert("RGB"))
    return arr if arr.size else None


def _color_factor(material) -> np.ndarray | None:
    """A material's constant colour (sRGB in [0, 1]) when it has one, else None."""
    if hasattr(material, "baseColorFactor"):  # glTF PBR material
        c = material.baseColorFactor
    else:  # OBJ/MTL SimpleMaterial: the diffuse colour
        c = getattr(material, "main_color", None)
    if c is None:
        return None
    c = np.asarray(c, np.float64).reshape(-1)[:3]
    return c / 255.0 if c.max() > 1.0 else c


def appearance_of(mesh: trimesh.Trimesh) -> Appearance | None:
    """The colours a mesh file brought with it, or None when it has none (use a material)."""
    vis = mesh.visual
    faces = mesh.faces
    if isinstance(vis, trimesh.visual.TextureVisuals):
        mat = vis.material
        img = _image_of(mat) if mat is not None else None
        if img is not None and vis.uv is not None and len(vis.uv) == len(mesh.vertices):
            factor = _color_factor(mat)
            if factor is not None and not np.allclose(factor, 1.0):
                img = np.clip(img * factor[None, None], 0, 255).astype(np.uint8)
            return Appearance(corner_uv=np.asarray(vis.uv, np.float32)[faces], image=img)
        factor = _color_factor(mat) if mat is not None else None
        if factor is None:
            return None
        return Appearance(corner_colors=np.broadcast_to(factor.astype(np.float32), faces.shape + (3,)).copy())
    if isinstance(vis, trimesh.visual.ColorVisuals):
        if vis.kind == "vertex":
            c = np.asarray(vis.vertex_colors, np.float32)[:, :3] / 255.0
            return Appearance(corner_colors=c[faces])
        if vis.kind == "face":
            c = np.asarray(vis.face_colors, np.float32)[:, :3] / 255.0
            return Appearance(corner_colors=np.repeat(c[:, None], 3, axis=1))
    return None


def load_mesh_file(path: str | Path) -> list[trimesh.Trimesh]:
    """Every triangle mesh in a file, in the file's frame, with its visuals.

    Raises MeshFileError when the file is missing, unreadable, or holds no triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshFileError(f"{path}: mesh file not found")
    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as e:  # trimesh raises many kinds (ValueError, KeyError, JSON errors, ...)
        raise MeshFileError(f"{path}: cannot read mesh file ({type(e).__name__}: {e})") from None
    meshes = []
    try:
        geoms = loaded.dump(concatenate=False)
    except Exception as e:
        raise MeshFileError(f"{path}: cannot read mesh file ({type(e).__name__}: {e})") from None
    for g in geoms:
        if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0:
            ok = np.all(np.isfinite(g.vertices))
            if not ok:
                raise MeshFileError(f"{path}: mesh has non-finite vertex coordinates")
            meshes.append(g)
    if not meshes:
        raise MeshFileError(f"{path}: no triangles in the file (empty, or only points/lines); expected a triangle mesh")
    if sum(float(m.area) for m in meshes) <= 0:
        raise MeshFileError(f"{path}: every triangle of the file has zero area; expected a triangle mesh")
    return meshes


def twin_json_path(mesh_path: str | Path) -> Path:
    """`TWIN.json` beside `TWIN.ply`."""
    return Path(mesh_path).with_suffix(".json")


def read_twin_info(mesh_path: str | Path) -> dict | None:
    """The TWIN.json beside a mesh file written by `simloc reconstruct`, or None for other meshes."""
    p = twin_json_path(mesh_path)
    if not p.is_file():
        if _ply_says_twin(mesh_path):
            raise MeshFileError(f"{mesh_path}: a digital twin (written by simloc reconstruct) without its {p.name}; "
                                f"it would render as a plain mesh in a new world frame. Put {p.name} back beside it "
                                f"(or reconstruct again)")
        return None
    try:
        info = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise MeshFileError(f"{p}: cannot parse the twin description ({e})") from None
    if not isinstance(info, dict) or info.get("format") != TWIN_FORMAT:
        return None
    check_shape(info, TWIN_SHAPE, p)  # the fields a render of the twin reads
    mesh = info.get("mesh")
    if isinstance(mesh, str) and mesh and mesh != Path(mesh_path).name:
        raise MeshFileError(f"{p}: field 'mesh' names {mesh!r}, not {Path(mesh_path).name!r}: this description "
                            f"belongs to another mesh (rename both files together, or fix the field)")
    return info


def _ply_says_twin(mesh_path: str | Path) -> bool:
    """Whether a PLY file's header carries simloc reconstruct's twin comment."""
    path = Path(mesh_path)
    if path.suffix.lower() != ".ply" or not path.is_file():
        return False
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    return TWIN_PLY_COMMENT in head.split(b"end_header", 1)[0]


def up_rotation(path: str | Path, up: str) -> tuple:
    """rotation_deg that turns a file's up axis into the world's z."""
    if up not in UP_AXES:
        raise SimlocError(f"unknown up axis {up!r}; choose one of {', '.join(UP_AXES)}")
    if up == "auto":
        up = "y" if Path(path).suffix.lower() in (".glb", ".gltf") else "z"
    return (90.0, 0.0, 0.0) if up == "y" else (0.0, 0.0, 0.0)


def load_mesh_parts(obj: ObjectSpec) -> list[Part]:
    """Parts (object frame, i.e. the file's frame scaled by `obj.scale`) of a mesh object.

    Each mesh in the file is one part of role "mesh"; its own colours ride in `part.appearance`.
    """
    if obj.scale <= 0:
        raise SimlocError(f"object {obj.name!r}: scale must be positive, got {obj.scale}")
    parts = []
    for m in load_mesh_file(obj.path):
        m = m.copy()
        if obj.scale != 1.0:
            m.apply_scale(obj.scale)
        app = appearance_of(m)
        plain = trimesh.Trimesh(m.vertices.copy(), m.faces.copy(), process=False)
        lo, hi = plain.bounds
        parts.append(Part(plain, "mesh", Solid("mesh", (lo + hi) / 2, (hi - lo) / 2), appearance=app))
    return parts


# ---------------------------------------------------------------- free space of meshes


def mesh_interior_mask(mesh_world: trimesh.Trimesh, origin: np.ndarray, pitch: float, shape) -> tuple | None:
    """Voxels (of the grid `origin`, `pitch`, `shape`) inside a closed, outward-facing mesh.

    Returns (index arrays) of interior voxels, or None when the mesh does not enclose a volume
    (open scans, inward-facing shells such as a scanned room): only its surface is then solid.
    """
    mesh_world = trimesh.Trimesh(mesh_world.vertices, mesh_world.faces, process=True)  # merge seams
    if not mesh_world.is_watertight or mesh_world.volume <= 0:
        return None
    shape = np.asarray(shape)
    lo, hi = mesh_world.bounds
    i0 = np.clip(np.floor((lo - origin) / pitch).astype(int), 0, shape - 1)
    i1 = np.clip(np.ceil((hi - origin) / pitch).astype(int) + 1, 0, shape)
    if np.any(i1 <= i0):
        return None
    # voxelise the surface densely, then fill the cavities it encloses
    i0 = np.maximum(i0 - 1, 0)
    i1 = np.minimum(i1 + 1, shape)
    shell = np.zeros(i1 - i0, bool)
    n = int(mesh_world.area / (pitch * pitch) * 8) + 2000
    pts, _ = trimesh.sample.sample_surface(mesh_world, n, seed=0)
    pts = np.concatenate([pts, mesh_world.vertices])
    idx = np.floor((pts - origin) / pitch + 0.5).astype(int) - i0
    ok = np.all((idx >= 0) & (idx < shell.shape), axis=1)
    shell[tuple(idx[ok].T)] = True
    filled = ndimage.binary_fill_holes(shell)
    if filled.sum() == shell.sum():  # the voxel shell leaked (thin parts): close it by one voxel
        filled = ndimage.binary_fill_holes(ndimage.binary_dilation(shell)) & ~_border(shell.shape)
    return tuple((np.argwhere(filled) + i0).T)


def _border(shape) -> np.ndarray:
    b = np.zeros(shape, bool)
    b[0], b[-1], b[:, 0], b[:, -1], b[:, :, 0], b[:, :, -1] = True, True, True, True, True, True
    return b


# ---------------------------------------------------------------- a mesh file as a scene


def _inside_camera(meshes, lo, hi, opts: MeshOptions, source: str = "mesh") -> CameraSpec:
    """A room-like mesh: a tour planned in its free space (simloc.scene.tour) at eye height."""
    ext = hi - lo
    inset = np.minimum(np.maximum(opts.clearance, 0.15 * ext), 0.45 * ext)
    vmin = lo + inset
    vmax = hi - inset
    vmin[2] = lo[2] + max(0.35 * ext[2], min(1.0, 0.45 * ext[2]))
    vmax[2] = lo[2] + max(0.55 * ext[2], min(1.7, 0.75 * ext[2]))
    vmin, vmax = _narrow(vmin, vmax, opts)
    region = (vmin[:2], vmax[:2])
    try:
        tour = plan_tour(meshes, lo, hi, opts.clearance, (vmin[2], vmax[2]), region, source=source)
    except TourPlanningError:
        if opts.volume_min is not None or opts.volume_max is not None:
            raise
        # no loop at eye height in the central part: anywhere in the room between 0.8 and 2.1 m
        band = (lo[2] + min(0.8, 0.3 * ext[2]), lo[2] + min(2.1, 0.85 * ext[2]))
        tour = plan_tour(meshes, lo, hi, opts.clearance, band, (lo[:2], hi[:2]), source=source,
                         prefer_z=(vmin[2] + vmax[2]) / 2)
        vmin = np.minimum(vmin, tour.waypoints.min(0) - [0.35, 0.35, 0.2])
        vmax = np.maximum(vmax, tour.waypoints.max(0) + [0.35, 0.35, 0.2])
        vmin, vmax = np.maximum(vmin, lo), np.minimum(vmax, hi)
    path = [tuple(map(float, p)) for p in tour.waypoints]
    c = tour.center
    look = [tuple(map(float, p)) for p in opts.look_at] if opts.look_at else _surround_targets(meshes, c)
    return CameraSpec(volume_min=tuple(map(float, vmin)), volume_max=tuple(map(float, vmax)), path=path,
                      look_at=look, clearance=opts.clearance, speed=(0.15, 0.4),
                      focus_distance=float(np.clip(0.5 * ext[:2].min(), 1.0, 2.5)))


def _surround_targets(meshes, center, n: int = 16) -> list:
    """Look-at targets for a camera inside a mesh: where horizontal and slightly downward rays from
    the tour's centre first hit the mesh (walls, furniture), so views look at content at a distance
    rather than at whatever is nearest."""
    scene = trimesh.util.concatenate(meshes)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    dirs = []
    for el in (0.0, np.radians(-20.0)):
        dirs.append(np.stack([np.cos(a) * np.cos(el), np.sin(a) * np.cos(el), np.full(n, np.sin(el))], 1))
    dirs = np.concatenate(dirs)
    origins = np.repeat(np.asarray(center, float)[None], len(dirs), axis=0)
    loc, idx, _ = scene.ray.intersects_location(origins, dirs, multiple_hits=False)
    if len(loc) == 0:
        return []
    # pull each hit 5 cm back towards the centre so the target is in front of the surface
    back = origins[idx] - loc
    back /= np.linalg.norm(back, axis=1, keepdims=True) + 1e-9
    return [tuple(map(float, p)) for p in loc + 0.05 * back]


def _outside_camera(lo, hi, opts: MeshOptions) -> CameraSpec:
    """An object-like mesh: orbit it at a distance where it fills most of the view, looking in."""
    ext = hi - lo
    center = (lo + hi) / 2
    half_diag = 0.5 * float(np.linalg.norm(ext))
    # depth camera half field of view ~ 28.7 deg horizontally, 22.3 deg vertically
    radius = max(half_diag / np.tan(np.radians(20.0)), 0.5 * float(np.linalg.norm(ext[:2])) + opts.clearance + 0.3)
    height = center[2] + 0.35 * ext[2] + 0.15 * radius
    a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    path = [(float(center[0] + radius * np.cos(t)), float(center[1] + radius * np.sin(t)),
             float(height + 0.05 * radius * np.sin(3 * t))) for t in a]
    margin = 0.35 * radius
    vmin = np.array([center[0] - radius - margin, center[1] - radius - margin, height - margin])
    vmax = np.array([center[0] + radius + margin, center[1] + radius + margin, height + margin])
    vmin, vmax = _narrow(vmin, vmax, opts)
    if opts.look_at:
        look = [tuple(map(float, p)) for p in opts.look_at]
    else:
        look = [tuple(map(float, center))]
    return CameraSpec(volume_min=tuple(map(float, vmin)), volume_max=tuple(map(float, vmax)), path=path,
                      look_at=look, clearance=opts.clearance, speed=(0.1, 0.3), focus_distance=float(radius),
                      view="inward")


def _narrow(vmin, vmax, opts: MeshOptions):
    """Both of --volume-min/--volume-max replace the automatic volume; one alone narrows it."""
    vmin, vmax = np.array(vmin, float), np.array(vmax, float)
    if opts.volume_min is not None and opts.volume_max is not None:
        vmin, vmax = np.asarray(opts.volume_min, float), np.asarray(opts.volume_max, float)
    elif opts.volume_min is not None:
        vmin = np.maximum(vmin, opts.volume_min)
    elif opts.volume_max is not None:
        vmax = np.minimum(vmax, opts.volume_max)
    if not np.all(vmin < vmax):
        raise SimlocError(f"camera volume is empty: min {vmin.round(3).tolist()} is not below max "
                          f"{vmax.round(3).tolist()} in every axis (check --volume-min/--volume-max)")
    return vmin, vmax


def is_room_like(lo, hi) -> bool:
    """A mesh large enough to stand in (>= 1.5 m in both horizontal directions and in height)."""
    ext = np.asarray(hi) - np.asarray(lo)
    return bool(ext[0] >= 1.5 and ext[1] >= 1.5 and ext[2] >= 1.5)


def scene_from_mesh_file(path: str | Path, scale: float = 1.0, up: str = "auto", camera: str = "auto",
                         volume_min=None, volume_max=None, look_at=None, clearance: float = 0.3) -> SceneSpec:
    """A scene made of one mesh file, with a camera volume planned from its bounds and occupancy.

    camera: "inside" walks a tour through the mesh's interior looking outwards (a scanned room),
    "outside" orbits it looking at its centre or the look-at targets (an object), "auto" picks
    inside when the mesh is room-sized (`is_room_like`). volume_min/max (world metres, after
    scale and up) narrow the automatic camera volume; both together replace it, and the tour is
    then an ellipse inside them.
    """
    opts = MeshOptions(scale=float(scale), up=up, camera=camera,
                       volume_min=None if volume_min is None else tuple(map(float, volume_min)),
                       volume_max=None if volume_max is None else tuple(map(float, volume_max)),
                       look_at=None if not look_at else [tuple(map(float, p)) for p in look_at],
                       clearance=float(clearance))
    path = Path(path)
    twin = read_twin_info(path)
    if twin is not None and (opts.scale != 1.0 or up not in ("auto", "z")):
        raise SimlocError(f"{path} is a digital twin in its source's world frame ({twin.get('world_frame')}): "
                          f"--scale and --up would move it out of that frame")
    if opts.scale <= 0:
        raise SimlocError(f"--scale must be positive, got {opts.scale}")
    if opts.clearance <= 0:
        raise SimlocError(f"--clearance must be positive, got {opts.clearance}")
    if camera not in CAMERA_MODES:
        raise SimlocError(f"unknown camera mode {camera!r}; choose one of {', '.join(CAMERA_MODES)}")
    obj = ObjectSpec(type="mesh", name=path.stem, path=str(path), scale=opts.scale,
                     rotation_deg=up_rotation(path, up), material=MESH_MATERIAL)
    T = object_transform(obj)
    meshes = []
    for p in load_mesh_parts(obj):
        m = p.mesh.copy()
        m.apply_transform(T)
        meshes.append(m)
    lo = np.min([m.bounds[0] for m in meshes], axis=0)
    hi = np.max([m.bounds[1] for m in meshes], axis=0)
    hi = np.maximum(hi, lo + 1e-3)  # a flat mesh (a floor plan) still gets a volume
    check_scene_extent(lo, hi, str(path), pad=1.0)  # the grid of build_scene covers the bounds + 0.5 m
    inside = camera == "inside" or (camera == "auto" and is_room_like(lo, hi))
    cam = _inside_camera(meshes, lo, hi, opts, str(path)) if inside else _outside_camera(lo, hi, opts)
    if opts.volume_min is not None and opts.volume_max is not None:
        cam.path = None  # an ellipse inside the user's volume
    elif cam.path is not None:
        v0, v1 = np.asarray(cam.volume_min), np.asarray(cam.volume_max)
        pts = []
        for p in cam.path:  # clipped into the volume, without repeated consecutive waypoints
            q = tuple(map(float, np.clip(p, v0, v1)))
            if not pts or np.linalg.norm(np.subtract(q, pts[-1])) > 1e-3:
                pts.append(q)
        if len(pts) > 1 and np.linalg.norm(np.subtract(pts[0], pts[-1])) <= 1e-3:
            pts.pop()
        cam.path = pts if len(pts) >= 3 else None
    ext = hi - lo
    top = ((lo + hi) / 2)
    top[2] = hi[2] + max(0.5, 0.5 * ext[2])
    spec = SceneSpec(
        name=path.stem,
        description=f"mesh file {path.name} ({'camera inside' if inside else 'camera orbiting outside'})",
        seed=0,
        materials={MESH_MATERIAL: MaterialSpec(MESH_MATERIAL, texture="noise", color=(0.7, 0.68, 0.64),
                                               params={"scale": 0.2, "contrast": 0.5})},
        objects=[obj],
        camera=cam,
        ambient=0.55,
        lights=[LightSpec(position=tuple(map(float, top)), intensity=0.5, falloff=float(max(3.0, ext.max())))],
        double_sided=True,  # scans and CAD exports often have inconsistent winding
        source=str(path),
    )
    if twin is not None:  # the twin's colours are the scene's recorded appearance: no relighting
        spec.ambient, spec.lights, spec.twin = 1.0, [], twin
        spec.description = f"digital twin of {twin.get('source', {}).get('data')} ({twin.get('world_frame')})"
    return spec
