"""Scene files (TOML): parsing into a `SceneSpec`, with errors that name the file, the key and
what was expected. The format is documented in docs/scenes.md; `scenes/room.toml` is a complete
example.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from simloc.errors import SimlocError
from simloc.scene.shapes import TEMPLATES
from simloc.scene.textures import TEXTURES

CAMERA_VIEWS = ("outward", "inward", "ahead")


class SceneFileError(SimlocError):
    """A scene file is unreadable or a key has a wrong value."""


@dataclass
class MaterialSpec:
    name: str
    texture: str = "plain"
    color: tuple = (0.7, 0.7, 0.7)
    params: dict = field(default_factory=dict)
    density: float | None = None  # texels per metre; None = the scene default
    ir_absorbing: bool = False  # Kinect depth models drop these pixels
    specular: bool = False
    seed: int | None = None  # seed of this material's textures; None = the scene's seed


@dataclass
class ObjectSpec:
    type: str
    name: str
    size: tuple = (1.0, 1.0, 1.0)
    position: tuple = (0.0, 0.0, 0.0)
    rotation_deg: tuple = (0.0, 0.0, 0.0)  # extrinsic x, y, z (z = yaw), degrees
    material: str | None = None
    materials: dict = field(default_factory=dict)  # role -> material
    options: dict = field(default_factory=dict)
    path: str | None = None  # type = "mesh"
    scale: float = 1.0


@dataclass
class RoomSpec:
    size: tuple  # x, y, z (height), metres; the room spans [0, size]
    floor: str
    ceiling: str
    walls: list  # materials of the walls at y = 0, x = max, y = max, x = 0


@dataclass
class CameraSpec:
    volume_min: tuple
    volume_max: tuple
    path: list | None = None  # closed tour of waypoints; None = an ellipse inside the volume
    look_at: list = field(default_factory=list)
    clearance: float = 0.3  # minimum distance from geometry, metres
    speed: tuple = (0.15, 0.4)  # m/s range of the walking speed
    focus_distance: float = 2.0  # preferred distance to the look-at target, metres
    view: str = "outward"  # outward from the tour's centre, inward (at an object), ahead (along the tour)


@dataclass
class LightSpec:
    position: tuple
    intensity: float = 1.0
    falloff: float = 3.0  # distance (m) at which the light is down to half


@dataclass
class SceneSpec:
    name: str
    description: str = ""
    seed: int = 0
    materials: dict = field(default_factory=dict)
    objects: list = field(default_factory=list)
    room: RoomSpec | None = None
    camera: CameraSpec | None = None
    ambient: float = 0.5
    lights: list = field(default_factory=list)
    sequences: int = 6
    test_sequences: int = 2
    frames_per_sequence: int = 1000
    test_ids: list | None = None  # which sequences (1-based) are test ones; None = spread evenly
    texel_density: float = 150.0
    double_sided: bool = False
    source: str = "<memory>"
    twin: dict | None = None  # TWIN.json of a digital twin mesh (simloc reconstruct), else None


class _Keys:
    """Typed access to a TOML table that names file and key path in every error."""

    def __init__(self, table: dict, where: str, file: str):
        if not isinstance(table, dict):
            raise SceneFileError(f"{file}: {where or 'top level'}: expected a table, got {type(table).__name__}")
        self.t, self.where, self.file = table, where, file

    def _key(self, k):
        return f"{self.where}.{k}" if self.where else k

    def err(self, k, msg):
        return SceneFileError(f"{self.file}: key '{self._key(k)}': {msg}")

    def get(self, k, kind, default=..., n=None):
        if k not in self.t:
            if default is ...:
                raise self.err(k, f"missing (expected {kind})")
            return default
        v = self.t[k]
        if kind == "number":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise self.err(k, f"expected a number, got {v!r}")
            return float(v)
        if kind == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                raise self.err(k, f"expected an integer, got {v!r}")
            return v
        if kind == "string":
            if not isinstance(v, str):
                raise self.err(k, f"expected a string, got {v!r}")
            return v
        if kind == "bool":
            if not isinstance(v, bool):
                raise self.err(k, f"expected true or false, got {v!r}")
            return v
        if kind == "vector":
            ok = isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            if not ok or (n is not None and len(v) != n):
                raise self.err(k, f"expected a list of {n or 'some'} numbers, got {v!r}")
            return tuple(float(x) for x in v)
        if kind == "points":
            if not isinstance(v, list) or not all(
                isinstance(p, list) and len(p) == 3 and all(isinstance(x, (int, float)) for x in p) for p in v
            ):
                raise self.err(k, f"expected a list of [x, y, z] points, got {v!r}")
            return [tuple(float(x) for x in p) for p in v]
        if kind == "table":
            if not isinstance(v, dict):
                raise self.err(k, f"expected a table, got {v!r}")
            return v
        raise AssertionError(kind)

    def sub(self, k, default=...):
        v = self.get(k, "table", default)
        return None if v is None else _Keys(v, self._key(k), self.file)

    def check_known(self, known):
        for k in self.t:
            if k not in known:
                raise self.err(k, f"unknown key; known keys here: {', '.join(sorted(known))}")


def load_scene_file(path: str | Path) -> SceneSpec:
    """Parse a TOML scene file. Raises SceneFileError naming the file and key on any mistake."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SceneFileError(f"{path}: scene file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneFileError(f"{path}: cannot read scene file ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise SceneFileError(f"{path}: not valid TOML ({e})") from None
    return parse_scene(data, str(path), base_dir=path.parent)


def parse_scene(data: dict, file: str = "<scene>", base_dir: Path | None = None) -> SceneSpec:
    """A scene file's parsed TOML as a SceneSpec: one parser per section, in the order they refer to
    each other (materials before the room and objects that name them)."""
    top = _Keys(data, "", file)
    top.check_known({"name", "description", "seed", "split", "room", "materials", "objects",
                     "camera", "lighting", "texel_density", "double_sided"})
    spec = SceneSpec(
        name=top.get("name", "string"),
        description=top.get("description", "string", ""),
        seed=top.get("seed", "int", 0),
        texel_density=top.get("texel_density", "number", 150.0),
        double_sided=top.get("double_sided", "bool", False),
        source=file,
    )
    _parse_split(top.sub("split", None), spec)
    _parse_materials(top.sub("materials"), spec)
    _parse_room(top.sub("room", None), spec)
    _parse_objects(top, data.get("objects", []), spec, file, base_dir)
    _parse_camera(top.sub("camera", None), spec)
    _parse_lighting(top.sub("lighting", None), spec, file)
    if spec.room is None and not spec.objects:
        raise SceneFileError(f"{file}: the scene has neither a [room] nor any [[objects]]")
    return spec


def _parse_split(split: _Keys | None, spec: SceneSpec) -> None:
    """[split]: sequences, test_sequences, frames_per_sequence, test_ids."""
    if not split:
        return
    split.check_known({"sequences", "test_sequences", "frames_per_sequence", "test_ids"})
    spec.sequences = split.get("sequences", "int", spec.sequences)
    spec.test_sequences = split.get("test_sequences", "int", spec.test_sequences)
    spec.frames_per_sequence = split.get("frames_per_sequence", "int", spec.frames_per_sequence)
    if not 0 < spec.test_sequences < spec.sequences:
        raise split.err("test_sequences", f"must be between 1 and sequences - 1 = {spec.sequences - 1}")
    if "test_ids" in split.t:
        ids = split.t["test_ids"]
        ok = isinstance(ids, list) and all(isinstance(k, int) and not isinstance(k, bool) for k in ids)
        if not ok or len(ids) != spec.test_sequences or len(set(ids)) != len(ids) \
                or not all(1 <= k <= spec.sequences for k in ids):
            raise split.err("test_ids", f"expected {spec.test_sequences} distinct sequence numbers in "
                                        f"1..{spec.sequences}, got {ids!r}")
        spec.test_ids = sorted(ids)


def _parse_materials(mats: _Keys, spec: SceneSpec) -> None:
    """[materials.NAME]: texture, colour and flags of each material."""
    for name in mats.t:
        m = mats.sub(name)
        m.check_known({"texture", "color", "params", "density", "ir_absorbing", "specular", "seed"})
        texture = m.get("texture", "string", "plain")
        if texture not in TEXTURES:
            raise m.err("texture", f"unknown texture {texture!r}; known: {', '.join(TEXTURES.names())}")
        color = m.get("color", "vector", (0.7, 0.7, 0.7), n=3)
        if not all(0 <= c <= 1 for c in color):
            raise m.err("color", f"expected RGB values in [0, 1], got {list(color)}")
        spec.materials[name] = MaterialSpec(
            name=name, texture=texture, color=color, params=m.get("params", "table", {}),
            density=m.get("density", "number", None), ir_absorbing=m.get("ir_absorbing", "bool", False),
            specular=m.get("specular", "bool", False), seed=m.get("seed", "int", None),
        )


def _material_ref(keys: _Keys, k: str, spec: SceneSpec, default=...):
    """A key naming a material defined in [materials] (None when optional and absent)."""
    name = keys.get(k, "string", default)
    if name is not None and name not in spec.materials:
        raise keys.err(k, f"unknown material {name!r}; defined: {', '.join(sorted(spec.materials))}")
    return name


def _parse_room(room: _Keys | None, spec: SceneSpec) -> None:
    """[room]: size and the materials of floor, ceiling and walls."""
    if not room:
        return
    room.check_known({"size", "floor", "ceiling", "walls"})
    size = room.get("size", "vector", n=3)
    if min(size) <= 0:
        raise room.err("size", f"expected positive sizes, got {list(size)}")
    walls = room.t.get("walls")
    if isinstance(walls, str):
        walls = [walls] * 4
    if not (isinstance(walls, list) and len(walls) == 4 and all(isinstance(w, str) for w in walls)):
        raise room.err("walls", "expected a material name or a list of 4 (walls at y=0, x=max, y=max, x=0)")
    for w in walls:
        if w not in spec.materials:
            raise room.err("walls", f"unknown material {w!r}; defined: {', '.join(sorted(spec.materials))}")
    spec.room = RoomSpec(size=size, floor=_material_ref(room, "floor", spec),
                         ceiling=_material_ref(room, "ceiling", spec), walls=walls)


def _parse_objects(top: _Keys, objs, spec: SceneSpec, file: str, base_dir: Path | None) -> None:
    """[[objects]]: templates and mesh files with their placement and materials."""
    if not isinstance(objs, list):
        raise top.err("objects", "expected an array of tables ([[objects]])")
    for i, o in enumerate(objs):
        ok = _Keys(o, f"objects[{i}]", file)
        ok.check_known({"type", "name", "size", "position", "rotation_deg", "yaw_deg", "material",
                        "materials", "options", "path", "scale"})
        typ = ok.get("type", "string")
        if typ != "mesh" and typ not in TEMPLATES:
            raise ok.err("type", f"unknown object type {typ!r}; known: {', '.join(TEMPLATES.names() + ['mesh'])}")
        rot = ok.get("rotation_deg", "vector", (0.0, 0.0, 0.0), n=3)
        if "yaw_deg" in o:
            rot = (rot[0], rot[1], ok.get("yaw_deg", "number"))
        roles = ok.get("materials", "table", {})
        for role, mname in roles.items():
            if mname not in spec.materials:
                defined = ", ".join(sorted(spec.materials))
                raise ok.err(f"materials.{role}", f"unknown material {mname!r}; defined: {defined}")
        path = ok.get("path", "string", None)
        if typ == "mesh":
            if path is None:
                raise ok.err("path", "missing (a mesh object needs a file path)")
            if base_dir is not None and not Path(path).is_absolute():
                path = str(base_dir / path)
        spec.objects.append(ObjectSpec(
            type=typ, name=ok.get("name", "string", f"{typ}{i}"),
            size=ok.get("size", "vector", (1.0, 1.0, 1.0), n=3),
            position=ok.get("position", "vector", (0.0, 0.0, 0.0), n=3), rotation_deg=rot,
            material=_material_ref(ok, "material", spec, None), materials=dict(roles),
            options=ok.get("options", "table", {}), path=path, scale=ok.get("scale", "number", 1.0),
        ))
        if spec.objects[-1].material is None and not roles and typ != "mesh":
            raise ok.err("material", "missing (give `material` or a `materials` table of roles)")


def _parse_camera(cam: _Keys | None, spec: SceneSpec) -> None:
    """[camera]: the volume, tour, targets, clearance, speed and view of the trajectories."""
    if not cam:
        return
    cam.check_known({"volume_min", "volume_max", "path", "look_at", "clearance", "speed", "focus_distance",
                     "view"})
    vmin = cam.get("volume_min", "vector", n=3)
    vmax = cam.get("volume_max", "vector", n=3)
    if not all(a < b for a, b in zip(vmin, vmax)):
        raise cam.err("volume_max", f"must exceed volume_min in every axis, got {list(vmin)} .. {list(vmax)}")
    path_pts = cam.get("path", "points", None)
    if path_pts is not None and len(path_pts) < 3:
        raise cam.err("path", "a tour needs at least 3 waypoints")
    speed = cam.get("speed", "vector", (0.15, 0.4), n=2)
    if not 0 < speed[0] <= speed[1]:
        raise cam.err("speed", f"expected [min, max] with 0 < min <= max, got {list(speed)}")
    spec.camera = CameraSpec(
        volume_min=vmin, volume_max=vmax, path=path_pts, look_at=cam.get("look_at", "points", []),
        clearance=cam.get("clearance", "number", 0.3), speed=speed,
        focus_distance=cam.get("focus_distance", "number", 2.0),
        view=cam.get("view", "string", "outward"),
    )
    if spec.camera.view not in CAMERA_VIEWS:
        raise cam.err("view", f"expected one of {', '.join(CAMERA_VIEWS)}, got {spec.camera.view!r}")


def _parse_lighting(light: _Keys | None, spec: SceneSpec, file: str) -> None:
    """[lighting]: ambient level and [[lighting.lights]]."""
    if not light:
        return
    light.check_known({"ambient", "lights"})
    spec.ambient = light.get("ambient", "number", spec.ambient)
    lights = light.t.get("lights", [])
    if not isinstance(lights, list):
        raise light.err("lights", "expected an array of tables ([[lighting.lights]])")
    for i, item in enumerate(lights):
        lk = _Keys(item, f"lighting.lights[{i}]", file)
        lk.check_known({"position", "intensity", "falloff"})
        spec.lights.append(LightSpec(position=lk.get("position", "vector", n=3),
                                     intensity=lk.get("intensity", "number", 1.0),
                                     falloff=lk.get("falloff", "number", 3.0)))


def object_transform(obj: ObjectSpec) -> np.ndarray:
    """(4, 4) object-to-world transform of an object: rotation (xyz Euler, degrees), then position."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", obj.rotation_deg, degrees=True).as_matrix()
    T[:3, 3] = obj.position
    return T
