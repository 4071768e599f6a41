"""Object templates for scene files: primitives and furniture built from boxes, cylinders and
spheres.

Each template takes the object's `size` (x width, y depth, z height in metres, in the
object's own frame: x right, y back, z up, front facing -y, origin at the centre of the
bottom face) and returns `Part`s in that frame. A part names a material *role* (`top`, `legs`,
...); the scene file maps roles to materials.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from simloc.registry import Registry


@dataclass
class Solid:
    """The volume a part occupies, for free-space computation (object frame)."""

    kind: str  # "box" | "cylinder" | "sphere" | "mesh"
    center: np.ndarray
    half: np.ndarray  # box: half extents; cylinder: (r, r, half height); sphere: (r, r, r)


@dataclass
class Part:
    mesh: trimesh.Trimesh
    role: str
    solid: Solid | None
    appearance: object = None  # simloc.meshes.Appearance: a mesh file's own colours or texture


TEMPLATES: Registry = Registry("object type")


def box_part(center, extents, role: str) -> Part:
    center = np.asarray(center, float)
    extents = np.asarray(extents, float)
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return Part(m, role, Solid("box", center, extents / 2))


def cylinder_part(center, radius: float, height: float, role: str, sections: int = 24) -> Part:
    center = np.asarray(center, float)
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation(center)
    return Part(m, role, Solid("cylinder", center, np.array([radius, radius, height / 2])))


def sphere_part(center, radius: float, role: str) -> Part:
    center = np.asarray(center, float)
    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    m.apply_translation(center)
    return Part(m, role, Solid("sphere", center, np.full(3, radius)))


def _size(size, n=3):
    s = np.asarray(size, float).reshape(-1)
    if s.size != n or np.any(s <= 0):
        raise ValueError(f"size must be {n} positive numbers, got {list(np.atleast_1d(size))}")
    return s


@TEMPLATES.register("box")
def box(size, opts):
    w, d, h = _size(size)
    return [box_part([0, 0, h / 2], [w, d, h], "body")]


@TEMPLATES.register("cylinder")
def cylinder(size, opts):
    w, d, h = _size(size)
    return [cylinder_part([0, 0, h / 2], min(w, d) / 2, h, "body")]


@TEMPLATES.register("sphere")
def sphere(size, opts):
    w, d, h = _size(size)
    r = min(w, d, h) / 2
    return [sphere_part([0, 0, r], r, "body")]


@TEMPLATES.register("table")
def table(size, opts):
    w, d, h = _size(size)
    t = opts.get("top_thickness", 0.04)
    leg = opts.get("leg", 0.05)
    parts = [box_part([0, 0, h - t / 2], [w, d, t], "top")]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(box_part([sx * (w / 2 - leg), sy * (d / 2 - leg), (h - t) / 2],
                                  [leg, leg, h - t], "legs"))
    return parts


@TEMPLATES.register("chair")
def chair(size, opts):
    w, d, h = _size(size)
    seat_h = opts.get("seat_height", 0.45)
    t, leg = 0.04, 0.035
    parts = [box_part([0, 0, seat_h - t / 2], [w, d, t], "seat"),
             box_part([0, d / 2 - t / 2, (seat_h + h) / 2], [w, t, h - seat_h], "back")]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(box_part([sx * (w / 2 - leg), sy * (d / 2 - leg), (seat_h - t) / 2],
                                  [leg, leg, seat_h - t], "legs"))
    return parts


@TEMPLATES.register("shelf")
def shelf(size, opts):
    """Open bookshelf: sides, back, boards and a row of books on every board."""
    w, d, h = _size(size)
    n = int(opts.get("shelves", 4))
    t = 0.025
    parts = [box_part([-w / 2 + t / 2, 0, h / 2], [t, d, h], "frame"),
             box_part([w / 2 - t / 2, 0, h / 2], [t, d, h], "frame"),
             box_part([0, d / 2 - t / 2, h / 2], [w - 2 * t, t, h], "frame")]
    gap = (h - t) / n
    for i in range(n + 1):
        z = i * gap + t / 2
        parts.append(box_part([0, 0, z], [w - 2 * t, d - t, t], "frame"))
        if i < n and opts.get("books", True):
            bh = gap * 0.75
            parts.append(box_part([0, t / 2, z + t / 2 + bh / 2],
                                  [w - 2 * t - 0.01, (d - t) * 0.8, bh], "books"))
    return parts


@TEMPLATES.register("cabinet")
def cabinet(size, opts):
    """Closed cabinet with door fronts proud of the body and bar handles (repetitive fronts)."""
    w, d, h = _size(size)
    doors = int(opts.get("doors", 2))
    parts = [box_part([0, 0.01, h / 2], [w, d - 0.02, h], "body")]
    dw = w / doors
    for i in range(doors):
        cx = -w / 2 + dw * (i + 0.5)
        parts.append(box_part([cx, -d / 2 + 0.01, h / 2], [dw - 0.006, 0.02, h - 0.01], "front"))
        hx = cx + (dw / 2 - 0.06) * (1 if i % 2 else -1)
        parts.append(box_part([hx, -d / 2 - 0.015, h * 0.55], [0.02, 0.02, min(0.25, h * 0.4)],
                              "handles"))
    return parts


@TEMPLATES.register("sofa")
def sofa(size, opts):
    w, d, h = _size(size)
    arm = 0.18
    seat_h = 0.42
    return [box_part([0, 0, seat_h / 2], [w, d, seat_h], "body"),
            box_part([0, d / 2 - 0.1, (seat_h + h) / 2], [w, 0.2, h - seat_h], "body"),
            box_part([-w / 2 + arm / 2, 0, 0.3], [arm, d, 0.6], "body"),
            box_part([w / 2 - arm / 2, 0, 0.3], [arm, d, 0.6], "body"),
            box_part([-(w - 2 * arm) / 4, -0.05, seat_h + 0.06], [(w - 2 * arm) / 2 - 0.02, d - 0.3, 0.12], "cushions"),
            box_part([(w - 2 * arm) / 4, -0.05, seat_h + 0.06], [(w - 2 * arm) / 2 - 0.02, d - 0.3, 0.12], "cushions")]


@TEMPLATES.register("monitor")
def monitor(size, opts):
    """Flat screen on a stand; `size` is the panel (w, depth, total height)."""
    w, d, h = _size(size)
    panel_h = h * 0.7
    return [box_part([0, 0.05, 0.01], [w * 0.35, 0.18, 0.02], "body"),
            box_part([0, 0.08, (h - panel_h) / 2 + 0.01], [0.05, 0.03, h - panel_h], "body"),
            box_part([0, 0.05, h - panel_h / 2], [w, d, panel_h], "body"),
            box_part([0, 0.05 - d / 2 - 0.003, h - panel_h / 2], [w * 0.94, 0.006, panel_h * 0.9], "screen")]


@TEMPLATES.register("picture")
def picture(size, opts):
    """Framed picture; its back touches y = +depth/2, so place it flush against a wall."""
    w, d, h = _size(size)
    return [box_part([0, 0, h / 2], [w, d, h], "frame"),
            box_part([0, -d / 2 - 0.002, h / 2], [w * 0.9, 0.004, h * 0.9], "canvas")]


@TEMPLATES.register("lamp")
def lamp(size, opts):
    w, d, h = _size(size)
    r = min(w, d) / 2
    return [cylinder_part([0, 0, 0.015], r * 0.6, 0.03, "pole"),
            cylinder_part([0, 0, h / 2], 0.015, h, "pole", sections=8),
            cylinder_part([0, 0, h - 0.15], r, 0.3, "shade")]


@TEMPLATES.register("plant")
def plant(size, opts):
    w, d, h = _size(size)
    r = min(w, d) / 2
    pot_h = h * 0.35
    return [cylinder_part([0, 0, pot_h / 2], r * 0.6, pot_h, "pot"),
            sphere_part([0, 0, pot_h + (h - pot_h) / 2], min(r, (h - pot_h) / 2), "leaves")]


@TEMPLATES.register("rug")
def rug(size, opts):
    w, d, h = _size(size)
    return [box_part([0, 0, h / 2], [w, d, h], "body")]
