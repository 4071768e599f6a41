"""Building a scene: from a `SceneSpec` to one merged, textured, light-baked mesh for the
renderer, plus the free space that trajectories are planned in.

Speed comes from few draw calls (llvmpipe pays per draw call and light): every surface gets its own region ("chart") of
one texture atlas, so the whole scene is a single primitive. Lighting (ambient + Lambert point
lights, no cast shadows) is baked into vertex colours and the scene is drawn with
`RenderFlags.FLAT`. The vertex alpha carries the material flags (IR-absorbing, specular) that
the sensor models read back per pixel.
"""

from __future__ import annotations

import hashlib
import pickle
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy import ndimage

from simloc.errors import SimlocError
from simloc.scene import textures
from simloc.scene.extent import check_scene_extent
from simloc.scene.meshes import MAX_IMAGE_SIDE
from simloc.scene.shapes import TEMPLATES, Part, Solid
from simloc.scene.spec import MaterialSpec, ObjectSpec, SceneSpec, object_transform
from simloc.sensors.base import FLAG_IR_ABSORBING, FLAG_SPECULAR

ATLAS_WIDTH = 4096
CHART_PAD = 3  # texels of replicated border around every chart (no bleeding under bilinear)
MAX_EDGE = 0.3  # metres: faces are subdivided so that baked vertex lighting is smooth


@dataclass
class SceneGeometry:
    """What a render worker needs: plain arrays, cheap to pickle.

    positions: (V, 3) float32 world metres; indices: (F, 3) uint32; uv: (V, 2) float32;
    colors: (V, 4) float32, rgb = baked light multiplier, a = encoded material flags;
    atlas: (H, W, 3) uint8 sRGB albedo.
    """

    positions: np.ndarray
    indices: np.ndarray
    uv: np.ndarray
    colors: np.ndarray
    atlas: np.ndarray
    double_sided: bool = False
    face_part: np.ndarray | None = None  # (F,) int32: which scene part (object piece) each face belongs to


def flags_to_alpha(flags: np.ndarray) -> np.ndarray:
    """Material flag bits (0..3) -> vertex alpha in (0, 1]; decoded by `alpha_to_flags`."""
    return 1.0 - np.asarray(flags, np.float32) / 4.0


def alpha_to_flags(alpha_u8: np.ndarray) -> np.ndarray:
    """Rendered 8-bit alpha -> uint8 flag bits per pixel (background reads as 0)."""
    f = np.rint((255.0 - alpha_u8.astype(np.float32)) / 63.75)
    f[alpha_u8 == 0] = 0
    return np.clip(f, 0, 3).astype(np.uint8)


@dataclass
class FreeSpace:
    """Clearance (distance to the nearest geometry, metres) on a voxel grid."""

    origin: np.ndarray  # world position of voxel (0, 0, 0)'s centre
    pitch: float
    clearance: np.ndarray  # (X, Y, Z) float32, 0 inside geometry and outside the room

    def clearance_at(self, points: np.ndarray) -> np.ndarray:
        """Trilinear clearance at (N, 3) world points (0 outside the grid)."""
        idx = ((np.asarray(points, float) - self.origin) / self.pitch).T
        return ndimage.map_coordinates(self.clearance, idx, order=1, mode="constant", cval=0.0)

    def gradient_at(self, points: np.ndarray) -> np.ndarray:
        """Central-difference gradient of the clearance at (N, 3) points."""
        h = self.pitch
        g = np.zeros((len(points), 3))
        for a in range(3):
            e = np.zeros(3)
            e[a] = h
            g[:, a] = (self.clearance_at(points + e) - self.clearance_at(points - e)) / (2 * h)
        return g


@dataclass
class BuiltScene:
    spec: SceneSpec
    geometry: SceneGeometry
    collision: trimesh.Trimesh  # all geometry, world frame (for ray casting and previews)
    free: FreeSpace
    footprints: list  # (name, (4, 2) xy polygon or None) for floor-plan previews

    @property
    def bounds(self) -> np.ndarray:
        return self.collision.bounds


def _room_parts(spec: SceneSpec) -> list[tuple[Part, str, np.ndarray]]:
    """The room shell: six inward-facing quads, each with its own material."""
    room = spec.room
    sx, sy, sz = room.size
    out = []
    faces = [  # (material, normal, corner, s axis, t axis)
        (room.floor, (0, 0, 1), (0, 0, 0), (sx, 0, 0), (0, sy, 0)),
        (room.ceiling, (0, 0, -1), (0, 0, sz), (0, sy, 0), (sx, 0, 0)),
        (room.walls[0], (0, 1, 0), (0, 0, 0), (0, 0, sz), (sx, 0, 0)),
        (room.walls[1], (-1, 0, 0), (sx, 0, 0), (0, 0, sz), (0, sy, 0)),
        (room.walls[2], (0, -1, 0), (0, sy, 0), (sx, 0, 0), (0, 0, sz)),
        (room.walls[3], (1, 0, 0), (0, 0, 0), (0, sy, 0), (0, 0, sz)),
    ]
    for mat, n, c, a, b in faces:
        c, a, b = (np.asarray(v, float) for v in (c, a, b))
        verts = np.array([c, c + a, c + a + b, c + b])
        tris = np.array([[0, 1, 2], [0, 2, 3]])
        m = trimesh.Trimesh(verts, tris, process=False)
        if np.dot(m.face_normals[0], n) < 0:
            m.invert()
        out.append((Part(m, "shell", None), mat, np.eye(4)))
    return out


def _object_parts(spec: SceneSpec) -> list[tuple[Part, str, np.ndarray]]:
    out = []
    for obj in spec.objects:
        T = object_transform(obj)
        if obj.type == "mesh":
            from simloc.scene.meshes import load_mesh_parts  # mesh import lives with the scene library

            parts = load_mesh_parts(obj)
        else:
            try:
                parts = TEMPLATES.get(obj.type)(obj.size, obj.options)
            except ValueError as e:
                raise SimlocError(f"{spec.source}: object {obj.name!r}: {e}") from None
        for p in parts:
            mat = obj.materials.get(p.role, obj.material)
            if mat is None and getattr(p, "appearance", None) is not None:
                pass  # a mesh that brings its own colours needs no material
            elif mat is None:
                raise SimlocError(
                    f"{spec.source}: object {obj.name!r}: no material for role {p.role!r} "
                    f"(give `material` or `materials.{p.role}`)"
                )
            out.append((p, mat, T))
    return out


def _box_project(mesh: trimesh.Trimesh):
    """Split faces into 6 charts by dominant normal axis; metric (s, t) per corner.

    Returns a list of (face indices, st (n_faces, 3, 2)).
    """
    n = mesh.face_normals
    axis = np.argmax(np.abs(n), axis=1)
    sign = np.sign(n[np.arange(len(n)), axis])
    tri = mesh.triangles  # (F, 3, 3)
    charts = []
    st_axes = {0: (1, 2), 1: (0, 2), 2: (0, 1)}
    for a in range(3):
        for sg in (-1.0, 1.0):
            sel = np.nonzero((axis == a) & (sign == sg))[0]
            if len(sel) == 0:
                continue
            i, j = st_axes[a]
            st = tri[sel][:, :, [i, j]].copy()
            if sg < 0:
                st[..., 0] *= -1  # keep the image unmirrored when seen from the front
            charts.append((sel, st))
    return charts


class _ShelfPacker:
    def __init__(self, width: int):
        self.width = width
        self.x = 0
        self.y = 0
        self.row_h = 0

    def place(self, w: int, h: int) -> tuple[int, int]:
        if w > self.width:
            raise ValueError(f"chart of {w} px wider than the atlas ({self.width} px)")
        if self.x + w > self.width:
            self.y += self.row_h
            self.x = 0
            self.row_h = 0
        pos = (self.x, self.y)
        self.x += w
        self.row_h = max(self.row_h, h)
        return pos

    @property
    def height(self) -> int:
        return self.y + self.row_h


def _bake_light(points: np.ndarray, normals: np.ndarray, spec: SceneSpec) -> np.ndarray:
    """Per-vertex light multiplier: ambient + sum of Lambert point lights with falloff."""
    light = np.full(len(points), spec.ambient, np.float64)
    for L in spec.lights:
        d = np.asarray(L.position) - points
        dist = np.linalg.norm(d, axis=1) + 1e-9
        lam = np.clip(np.sum(normals * d, axis=1) / dist, 0.0, 1.0)
        light += L.intensity * lam / (1.0 + (dist / L.falloff) ** 2)
    return np.clip(light, 0.0, 1.0)


BUILD_CACHE = 2  # built scenes a process keeps (scene_cache_key -> BuiltScene), most recent last
_BUILT: OrderedDict[str, BuiltScene] = OrderedDict()


def build_scene(spec: SceneSpec, texel_scale: float = 1.0, grid_pitch: float = 0.05) -> BuiltScene:
    """Build the render mesh, texture atlas and free-space grid of a scene.

    texel_scale multiplies every material's texel density (previews use < 1). A process keeps the
    last BUILD_CACHE scenes it built, keyed by what the build reads (scene_cache_key: the spec and
    the loaded meshes, so an edited scene or mesh file builds again), and hands the same BuiltScene
    to every caller; its arrays are read-only so that no caller can change another's scene.
    """
    items = (_room_parts(spec) if spec.room else []) + _object_parts(spec)
    if not items:
        raise SimlocError(f"{spec.source}: the scene contains no geometry")
    key = scene_cache_key(spec, items, texel_scale, grid_pitch)
    built = _BUILT.get(key)
    if built is None:
        built = _freeze(_build(spec, items, texel_scale, grid_pitch))
        _BUILT[key] = built
        while len(_BUILT) > BUILD_CACHE:
            _BUILT.popitem(last=False)
    _BUILT.move_to_end(key)
    return built


def scene_cache_key(spec: SceneSpec, items, texel_scale: float, grid_pitch: float) -> str:
    """A digest of everything build_scene reads: the spec (pickled: its dataclasses hold only plain
    values) and each part's mesh, role, solid, own colours, material name and transform."""
    h = hashlib.sha256(pickle.dumps((spec, float(texel_scale), float(grid_pitch)), protocol=4))
    for part, mat, T in items:
        solid, app = part.solid, part.appearance
        for f in (part.mesh.vertices, part.mesh.faces, part.role, mat, T,
                  *((None,) if solid is None else (solid.kind, solid.center, solid.half)),
                  *((None,) if app is None else (app.corner_colors, app.corner_uv, app.image))):
            _digest(h, f)
    return h.hexdigest()


def _digest(h, value) -> None:
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.data)
    else:
        h.update(repr(value).encode())
    h.update(b"|")


def _freeze(built: BuiltScene) -> BuiltScene:
    g = built.geometry
    for a in (g.positions, g.indices, g.uv, g.colors, g.atlas, g.face_part, built.free.clearance, built.free.origin):
        if isinstance(a, np.ndarray):
            a.setflags(write=False)
    return built


def _build(spec: SceneSpec, items, texel_scale: float, grid_pitch: float) -> BuiltScene:
    corners = np.concatenate([trimesh.transform_points(trimesh.bounds.corners(p.mesh.bounds), T) for p, _, T in items])
    check_scene_extent(corners.min(0), corners.max(0), spec.source, grid_pitch, pad=0.5)  # before subdividing
    mat_names = list(spec.materials)
    # 1. charts: subdivided, unmerged geometry with metric surface coordinates
    charts = []  # (world tris (n,3,3), st (n,3,2), normals (n,3), material, chart seed)
    own = []  # (world tris, normals, material, Appearance, part index): meshes with their own colours
    for k, (part, mat_name, T) in enumerate(items):
        mesh = part.mesh
        if getattr(part, "appearance", None) is not None:
            own.append(_own_chart(part, T, spec.materials.get(mat_name) if mat_name else None, k))
            continue
        v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=MAX_EDGE)
        m = trimesh.Trimesh(v, f, process=False)
        for c, (sel, st) in enumerate(_box_project(m)):
            tri_world = trimesh.transform_points(m.triangles[sel].reshape(-1, 3), T).reshape(-1, 3, 3)
            nrm = m.face_normals[sel] @ T[:3, :3].T
            charts.append((tri_world, st, nrm, spec.materials[mat_name], (k, c)))
    # 2. atlas layout
    packer = _ShelfPacker(ATLAS_WIDTH)
    layout = []
    for _tri, st, _nrm, mat, _key in charts:
        density = (mat.density or spec.texel_density) * texel_scale
        lo = st.reshape(-1, 2).min(0)
        ext = st.reshape(-1, 2).max(0) - lo
        density = min(density, (ATLAS_WIDTH - 2 * CHART_PAD - 1) / max(ext.max(), 1e-6), 2048 / max(ext.max(), 1e-6))
        wh = np.maximum(np.ceil(ext * density).astype(int), 2)
        x, y = packer.place(int(wh[0]) + 2 * CHART_PAD, int(wh[1]) + 2 * CHART_PAD)
        layout.append((x, y, wh, lo, density))
    placed = {}  # one atlas chart per distinct image (meshes often share a texture)
    own_layout = [_place_own_chart(packer, c, texel_scale, placed) for c in own]
    atlas_h = max(8, packer.height)
    atlas = np.zeros((atlas_h, ATLAS_WIDTH, 3), np.uint8)
    # 3. textures, UVs, lighting, flags
    P, UV, COL, PART = [], [], [], []
    for (tri, st, nrm, mat, key), (x, y, wh, lo, density) in zip(charts, layout):
        w, h = int(wh[0]), int(wh[1])
        ss, tt = np.meshgrid(lo[0] + (np.arange(w) + 0.5) / density, lo[1] + (np.arange(h) + 0.5) / density)
        base_seed = spec.seed if getattr(mat, "seed", None) is None else mat.seed  # a material may bring its own
        seed = [base_seed, mat_names.index(mat.name), key[0], key[1]]
        rng = np.random.default_rng(np.random.SeedSequence(seed))
        tex = textures.generate(mat.texture, ss, tt, mat.color, mat.params, rng)
        # texture rows grow with t; flip so that t grows upward in the image like v
        tex = tex[::-1]
        tex = np.pad(tex, ((CHART_PAD, CHART_PAD), (CHART_PAD, CHART_PAD), (0, 0)), mode="edge")
        atlas[y:y + h + 2 * CHART_PAD, x:x + w + 2 * CHART_PAD] = tex
        px = x + CHART_PAD + (st[..., 0] - lo[0]) * density
        py = y + CHART_PAD + h - (st[..., 1] - lo[1]) * density  # image row of t
        uv = np.stack([px / ATLAS_WIDTH, 1.0 - py / atlas_h], axis=-1)
        pts = tri.reshape(-1, 3)
        light = _bake_light(pts, np.repeat(nrm, 3, axis=0), spec)
        flags = (FLAG_IR_ABSORBING if mat.ir_absorbing else 0) | (FLAG_SPECULAR if mat.specular else 0)
        col = np.empty((len(pts), 4), np.float32)
        col[:, :3] = light[:, None]
        col[:, 3] = flags_to_alpha(flags)
        P.append(pts)
        UV.append(uv.reshape(-1, 2))
        COL.append(col)
        PART.append(np.full(len(tri), key[0], np.int32))
    for c, place in zip(own, own_layout):
        pts, uv, col = _bake_own_chart(c, place, atlas, spec)
        P.append(pts)
        UV.append(uv)
        COL.append(col)
        PART.append(np.full(len(c[0]), c[4], np.int32))
    positions = np.concatenate(P).astype(np.float32)
    geometry = SceneGeometry(
        positions=positions,
        indices=np.arange(len(positions), dtype=np.uint32).reshape(-1, 3),
        uv=np.concatenate(UV).astype(np.float32),
        colors=np.concatenate(COL),
        atlas=atlas,
        double_sided=spec.double_sided,
        face_part=np.concatenate(PART),
    )
    collision = trimesh.Trimesh(positions.astype(np.float64), geometry.indices.astype(np.int64), process=True)
    free = compute_free_space(spec, items, collision, grid_pitch)
    footprints = [(obj.name, _footprint(obj)) for obj in spec.objects]
    return BuiltScene(spec, geometry, collision, free, footprints)


def _own_chart(part: Part, T: np.ndarray, mat: MaterialSpec | None, k: int):
    """A mesh with its own colours: world triangles, normals, flags material, appearance, part index."""
    m = part.mesh
    tri_world = trimesh.transform_points(m.triangles.reshape(-1, 3), T).reshape(-1, 3, 3)
    return (tri_world, m.face_normals @ T[:3, :3].T, mat, part.appearance, k)


def _place_own_chart(packer: _ShelfPacker, chart, texel_scale: float, placed: dict):
    """Atlas place of a mesh's own texture (downscaled to fit), or of a white 2x2 patch for colours."""
    app = chart[3]
    if app.image is None:
        img = np.full((2, 2, 3), 255, np.uint8)
    else:
        img = app.image
        side = min(MAX_IMAGE_SIDE * max(texel_scale, 0.1), ATLAS_WIDTH - 2 * CHART_PAD - 1)
        f = min(1.0, side / max(img.shape[:2]))
        if f < 1.0:
            import cv2

            img = cv2.resize(img, (max(2, int(img.shape[1] * f)), max(2, int(img.shape[0] * f))),
                             interpolation=cv2.INTER_AREA)
    import hashlib

    key = (img.shape, hashlib.sha1(np.ascontiguousarray(img).tobytes()).hexdigest())
    if key not in placed:
        placed[key] = packer.place(img.shape[1] + 2 * CHART_PAD, img.shape[0] + 2 * CHART_PAD)
    x, y = placed[key]
    return x, y, img


def _bake_own_chart(chart, place, atlas: np.ndarray, spec: SceneSpec):
    """Copy a mesh's own texture into the atlas and bake its colours and light into the vertices.

    Texture: atlas texels = the file's image, uv remapped into its chart; vertex colours = light.
    Vertex colours: atlas texels white, vertex colours = light x the file's colour.
    """
    tri, nrm, mat, app, _k = chart
    x, y, img = place
    h, w = img.shape[:2]
    atlas[y:y + h + 2 * CHART_PAD, x:x + w + 2 * CHART_PAD] = np.pad(
        img, ((CHART_PAD, CHART_PAD), (CHART_PAD, CHART_PAD), (0, 0)), mode="edge")
    atlas_h = atlas.shape[0]
    if app.corner_uv is not None:
        uv = app.corner_uv.astype(np.float64)
        uv = uv - np.floor(uv.min(axis=1, keepdims=True))  # each triangle into the first tile
        uv = np.clip(uv, 0.0, 1.0).reshape(-1, 2)
        px = x + CHART_PAD + uv[:, 0] * w
        py = y + CHART_PAD + (1.0 - uv[:, 1]) * h  # image row of v (v grows upwards)
    else:
        px = np.full(len(tri) * 3, x + CHART_PAD + 1.0)
        py = np.full(len(tri) * 3, y + CHART_PAD + 1.0)
    uv_atlas = np.stack([px / ATLAS_WIDTH, 1.0 - py / atlas_h], axis=-1)
    pts = tri.reshape(-1, 3)
    light = _bake_light(pts, np.repeat(nrm, 3, axis=0), spec)
    col = np.empty((len(pts), 4), np.float32)
    col[:, :3] = light[:, None]
    if app.corner_colors is not None:
        col[:, :3] *= app.corner_colors.reshape(-1, 3)
    flags = 0
    if mat is not None:
        flags = (FLAG_IR_ABSORBING if mat.ir_absorbing else 0) | (FLAG_SPECULAR if mat.specular else 0)
    col[:, 3] = flags_to_alpha(flags)
    return pts, uv_atlas, col


def _footprint(obj: ObjectSpec):
    if obj.type == "mesh":
        return None
    w, d, _ = obj.size
    corners = np.array([[-w / 2, -d / 2, 0], [w / 2, -d / 2, 0], [w / 2, d / 2, 0], [-w / 2, d / 2, 0]])
    T = object_transform(obj)
    return (corners @ T[:3, :3].T + T[:3, 3])[:, :2]


def _solid_mask(solid: Solid, T: np.ndarray, centers: np.ndarray) -> np.ndarray:
    local = (centers - T[:3, 3]) @ T[:3, :3] - solid.center
    if solid.kind == "box":
        return np.all(np.abs(local) <= solid.half, axis=1)
    if solid.kind == "cylinder":
        return (local[:, 0] ** 2 + local[:, 1] ** 2 <= solid.half[0] ** 2) & (np.abs(local[:, 2]) <= solid.half[2])
    if solid.kind == "sphere":
        return np.sum(local**2, axis=1) <= solid.half[0] ** 2
    raise ValueError(solid.kind)


def compute_free_space(spec: SceneSpec, items, collision: trimesh.Trimesh, pitch: float) -> FreeSpace:
    """Clearance grid: occupied = inside any part's solid, on any surface, or outside the room."""
    if spec.room:
        lo, hi = np.zeros(3), np.asarray(spec.room.size, float)
    else:
        lo, hi = collision.bounds[0] - 0.5, collision.bounds[1] + 0.5
        if spec.camera is not None:  # no room shell: the grid must also cover the camera volume
            margin = 2 * spec.camera.clearance + 0.2
            lo = np.minimum(lo, np.asarray(spec.camera.volume_min) - margin)
            hi = np.maximum(hi, np.asarray(spec.camera.volume_max) + margin)
    check_scene_extent(lo, hi, spec.source, pitch)  # the camera volume may widen it
    shape = np.maximum(np.ceil((hi - lo) / pitch).astype(int), 1)
    origin = lo + pitch / 2
    occ = np.zeros(shape, bool)
    for part, _mat, T in items:
        if part.solid is not None and part.solid.kind == "mesh":  # closed meshes are solid inside
            from simloc.scene.meshes import mesh_interior_mask

            inside = mesh_interior_mask(part.mesh.copy().apply_transform(T), origin, pitch, shape)
            if inside is not None:
                occ[inside] = True
            continue
        if part.solid is None:
            continue
        wb = trimesh.transform_points(trimesh.bounds.corners(part.mesh.bounds), T)
        i0 = np.clip(np.floor((wb.min(0) - origin) / pitch).astype(int), 0, shape - 1)
        i1 = np.clip(np.ceil((wb.max(0) - origin) / pitch).astype(int) + 1, 0, shape)
        if np.any(i1 <= i0):
            continue
        g = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(i0, i1)], indexing="ij"), -1).reshape(-1, 3)
        inside = _solid_mask(part.solid, T, origin + g * pitch)
        occ[tuple(g[inside].T)] = True
    # surfaces of everything (mesh objects included) by sampling
    pts, _ = trimesh.sample.sample_surface(collision, max(1000, int(collision.area / (pitch * pitch) * 2)),
                                                seed=0)
    idx = np.floor((pts - lo) / pitch).astype(int)
    ok = np.all((idx >= 0) & (idx < shape), axis=1)
    occ[tuple(idx[ok].T)] = True
    free = ~occ
    if spec.room:  # the room shell: the grid border is wall
        free[0, :, :] = free[-1, :, :] = free[:, 0, :] = free[:, -1, :] = free[:, :, 0] = free[:, :, -1] = False
    clearance = ndimage.distance_transform_edt(free).astype(np.float32) * pitch
    return FreeSpace(origin=origin, pitch=pitch, clearance=clearance)
