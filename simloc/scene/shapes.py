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

from simloc.errors import ParameterError
from simloc.format.registry import Registry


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
    appearance: object = None  # simloc.scene.meshes.Appearance: a mesh file's own colours or texture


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
        raise ParameterError(f"size must be {n} positive numbers, got {list(np.atleast_1d(size))}")
    return s


def _four_legs(w: float, d: float, leg: float, height: float) -> list[Part]:
    """Square legs of side `leg` standing on the floor at the corners of a w x d footprint."""
    return [box_part([sx * (w / 2 - leg), sy * (d / 2 - leg), height / 2], [leg, leg, height], "legs")
            for sx in (-1, 1) for sy in (-1, 1)]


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
    return [box_part([0, 0, h - t / 2], [w, d, t], "top"), *_four_legs(w, d, leg, h - t)]


@TEMPLATES.register("chair")
def chair(size, opts):
    w, d, h = _size(size)
    seat_h = opts.get("seat_height", 0.45)
    t, leg = 0.04, 0.035
    parts = [box_part([0, 0, seat_h - t / 2], [w, d, t], "seat"),
             box_part([0, d / 2 - t / 2, (seat_h + h) / 2], [w, t, h - seat_h], "back")]
    return parts + _four_legs(w, d, leg, seat_h - t)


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


# ---------------------------------------------------------------- templates of the sim-* scenes


@TEMPLATES.register("stairs")
def stairs(size, opts):
    """A straight staircase rising towards +y: `steps` solid steps (floor to tread), optional handrail.

    Looking up it, each riser hides the tread behind it; looking down, the treads hide the risers.
    """
    w, d, h = _size(size)
    n = int(opts.get("steps", 12))
    if n < 1:
        raise ParameterError(f"stairs: steps must be at least 1, got {n}")
    run, rise = d / n, h / n
    parts = [box_part([0, -d / 2 + (i + 0.5) * run, (i + 1) * rise / 2], [w, run, (i + 1) * rise], "steps")
             for i in range(n)]
    if opts.get("nosing", True):  # a thin lip on every tread: more depth edges
        parts += [box_part([0, -d / 2 + i * run + 0.01, (i + 1) * rise - 0.015], [w, 0.03, 0.03], "nosing")
                  for i in range(n)]
    if opts.get("handrail", True):
        x = w / 2 - 0.05
        for i in range(0, n, max(1, n // 4)):
            y = -d / 2 + (i + 0.5) * run
            parts.append(cylinder_part([x, y, (i + 1) * rise + 0.45], 0.02, 0.9, "rail", sections=8))
        L = float(np.hypot(d, h))
        rail = trimesh.creation.box(extents=[0.05, L, 0.05])
        ang = np.arctan2(h, d)
        rail.apply_transform(trimesh.transformations.rotation_matrix(ang, [1, 0, 0]))
        rail.apply_translation([x, 0, h / 2 + 0.9])
        parts.append(Part(rail, "rail", None))
    return parts


@TEMPLATES.register("fireplace")
def fireplace(size, opts):
    """Fireplace against a wall (back at y = +depth/2): surround with an opening, recessed firebox,
    logs, a mantel shelf and a hearth slab proud of it."""
    w, d, h = _size(size)
    ow, oh = w * opts.get("opening", 0.5), h * 0.55  # the opening
    side = (w - ow) / 2
    parts = [box_part([-(ow + side) / 2, 0, oh / 2], [side, d, oh], "surround"),
             box_part([(ow + side) / 2, 0, oh / 2], [side, d, oh], "surround"),
             box_part([0, 0, oh + (h - oh) / 2], [w, d, h - oh], "surround"),
             box_part([0, d / 2 - 0.04, oh / 2], [ow, 0.08, oh], "firebox"),
             box_part([0, -0.05, h + 0.03], [w + 0.2, d + 0.12, 0.06], "mantel"),
             box_part([0, -d / 2 - 0.2, 0.025], [w + 0.3, 0.4, 0.05], "hearth")]
    for k, (dx, z) in enumerate([(-0.08, 0.09), (0.09, 0.09), (0.0, 0.2)]):
        log = trimesh.creation.cylinder(radius=0.06, height=ow * 0.7, sections=12)
        log.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
        log.apply_transform(trimesh.transformations.rotation_matrix(0.25 * (k - 1), [0, 0, 1]))
        log.apply_translation([0, dx + 0.05, z])
        parts.append(Part(log, "logs", Solid("box", np.array([0, dx + 0.05, z]),
                                            np.array([ow * 0.35, 0.06, 0.06]))))
    return parts


@TEMPLATES.register("pumpkin")
def pumpkin(size, opts):
    """A ribbed, squashed pumpkin with a stem; `ribs` lobes."""
    w, d, h = _size(size)
    ribs = int(opts.get("ribs", 10))
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    v = m.vertices
    phi = np.arctan2(v[:, 1], v[:, 0])
    rad = 1.0 - 0.08 * np.abs(np.cos(ribs * phi / 2)) * (1 - v[:, 2] ** 2)
    v = v * rad[:, None]
    v[:, 2] *= 0.8 - 0.12 * v[:, 2] ** 2  # squashed, with dimples at the poles
    v = v * np.array([w / 2, d / 2, h * 0.85 / 1.6])
    v[:, 2] -= v[:, 2].min()
    body = trimesh.Trimesh(v, m.faces, process=False)
    top = float(v[:, 2].max())
    r = min(w, d, h * 0.85) / 2 * 0.8
    return [Part(body, "body", Solid("sphere", np.array([0, 0, top / 2]), np.full(3, min(r, top / 2)))),
            cylinder_part([0, 0, top + (h - top) / 2 - 0.01], min(w, d) * 0.04, h - top + 0.02, "stem", 10)]


@TEMPLATES.register("bust")
def bust(size, opts):
    """A mannequin head on a neck and base (the heads of 7-Scenes' `heads`)."""
    w, d, h = _size(size)
    base_h, neck_h = 0.12 * h, 0.25 * h
    head_h = h - base_h - neck_h * 0.7
    head = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    head.apply_scale([w * 0.42, d * 0.5, head_h / 2])
    cz = h - head_h / 2
    head.apply_translation([0, 0, cz])
    nose = box_part([0, -d * 0.5, cz - 0.05 * head_h], [w * 0.12, d * 0.15, head_h * 0.22], "head")
    return [cylinder_part([0, 0, base_h / 2], min(w, d) * 0.5, base_h, "base"),
            cylinder_part([0, 0, base_h + neck_h / 2], min(w, d) * 0.18, neck_h, "head", 16),
            Part(head, "head", Solid("sphere", np.array([0, 0, cz]), np.full(3, min(w * 0.42, head_h / 2) * 0.9))),
            nose]


@TEMPLATES.register("chess_set")
def chess_set(size, opts):
    """A chess board (8 x 8 squares on a frame) with pieces in a mid-game position.

    `size` is the board (w, d, frame height); the pieces stand on it. Roles: board, frame, white, black.
    """
    w, d, h = _size(size)
    sq = min(w, d) / 8.4
    parts = [box_part([0, 0, h / 2], [w, d, h], "frame"), box_part([0, 0, h + 0.002], [sq * 8, sq * 8, 0.004], "board")]
    rng = np.random.default_rng(int(opts.get("seed", 3)))
    z0 = h + 0.004
    for color, rows in (("white", (0, 1)), ("black", (7, 6))):
        for r_i, row in enumerate(rows):
            for col in range(8):
                if rng.random() < float(opts.get("taken", 0.3)):
                    continue
                advance = rng.integers(0, 3) if r_i == 1 and rng.random() < 0.4 else 0
                rr = row + advance * (1 if color == "white" else -1)
                x, y = (col - 3.5) * sq, (rr - 3.5) * sq
                ph = sq * (0.9 if r_i == 1 else rng.uniform(1.2, 1.9))
                r = sq * (0.28 if r_i == 1 else 0.34)
                parts.append(cylinder_part([x, y, z0 + ph * 0.35], r, ph * 0.7, color, 12))
                parts.append(sphere_part([x, y, z0 + ph * 0.78], r * 0.75, color))
    return parts


@TEMPLATES.register("kitchen_run")
def kitchen_run(size, opts):
    """A run of identical base cabinets (doors over drawers, bar handles) under one worktop:
    repetitive fronts. Roles: body, front, handles, top."""
    w, d, h = _size(size)
    n = int(opts.get("units", 4))
    top_t = 0.04
    ch = h - top_t
    parts = [box_part([0, 0.01, ch / 2 + 0.05], [w, d - 0.02, ch - 0.1], "body"),
             box_part([0, 0.04, 0.05], [w, d - 0.08, 0.1], "plinth"),
             box_part([0, -0.015, h - top_t / 2], [w + 0.02, d + 0.03, top_t], "top")]
    uw = w / n
    for i in range(n):
        cx = -w / 2 + uw * (i + 0.5)
        dz = ch - 0.2
        parts.append(box_part([cx, -d / 2 + 0.01, dz + 0.08], [uw - 0.006, 0.02, 0.15], "front"))  # drawer
        parts.append(box_part([cx, -d / 2 + 0.01, 0.1 + (dz - 0.1) / 2], [uw - 0.006, 0.02, dz - 0.1 - 0.006], "front"))
        parts.append(box_part([cx, -d / 2 - 0.015, dz + 0.08], [min(0.3, uw * 0.5), 0.02, 0.02], "handles"))
        parts.append(box_part([cx + uw / 2 - 0.06, -d / 2 - 0.015, dz - 0.15], [0.02, 0.02, 0.2], "handles"))
    return parts
