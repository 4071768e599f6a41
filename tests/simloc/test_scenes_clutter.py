"""A room with furniture as one mesh file: the automatic tour is planned in its free space (around
the boxes, at a height with room), fails only when no loop with the asked clearance exists and
then says how much the scene allows, and `simloc preview` renders it whatever the options."""

import numpy as np
import pytest
import trimesh

from simloc.render.preview import make_preview
from simloc.render.trajectory import plan_sequence
from simloc.scene.build import build_scene
from simloc.scene.meshes import scene_from_mesh_file
from simloc.scene.tour import TourPlanningError


def cluttered_room(path, seed: int) -> None:
    """A 4 x 3.5 x 2.6 m inward-facing shell with a dozen closed boxes of 0.3-0.9 m inside it, on
    the floor and at shelf heights, written as a vertex-coloured PLY by trimesh."""
    rng = np.random.default_rng(seed)
    room = trimesh.creation.box((4, 3.5, 2.6))
    room.apply_translation((2, 1.75, 1.3))
    room.invert()
    parts = [room]
    for _ in range(12):
        s = rng.uniform(0.3, 0.9, 3)
        box = trimesh.creation.box(s)
        box.apply_translation((rng.uniform(0.2, 3.8), rng.uniform(0.2, 3.3), rng.uniform(s[2] / 2, 1.8)))
        parts.append(box)
    mesh = trimesh.util.concatenate(parts)
    mesh.visual.vertex_colors = rng.uniform(0, 255, (len(mesh.vertices), 4)).astype(np.uint8)
    mesh.export(path)


# seeds whose rooms the placed-then-pushed tour could not render ("could not keep sequence 1 0.3 m
# away from geometry (closest 0.10 m)" for 3; 0.08 m for 10)
@pytest.mark.parametrize("seed,clearance", [(3, 0.3), (10, 0.3), (10, 0.2)])
def test_cluttered_room_gets_a_tour_with_the_clearance(tmp_path, seed, clearance):
    path = tmp_path / "room.ply"
    cluttered_room(path, seed)
    spec = scene_from_mesh_file(path, clearance=clearance)
    built = build_scene(spec)
    for k in range(6):
        P = plan_sequence(built, k, 6, 300, seed=0)[:, :3, 3]
        _, dist, _ = trimesh.proximity.closest_point(built.collision, P[::5])
        assert dist.min() >= 0.5 * clearance  # what render checks
        assert np.median(dist) >= clearance  # and it keeps the clearance most of the way
        assert np.all((P > [0, 0, 0]) & (P < [4, 3.5, 2.6]))
    way = np.asarray(spec.camera.path)
    assert np.ptp(way[:, 0]) > 1.0 and np.ptp(way[:, 1]) > 1.0  # a tour of the room, not a spot


def test_too_much_clearance_says_how_much_the_scene_allows(tmp_path):
    path = tmp_path / "room.ply"
    cluttered_room(path, 3)
    with pytest.raises(TourPlanningError, match=r"no closed camera tour keeps 1.5 m .* allows about") as e:
        scene_from_mesh_file(path, clearance=1.5)
    assert 0.3 < e.value.allowed < 1.5
    spec = scene_from_mesh_file(path, clearance=round(e.value.allowed - 0.005, 2))  # what it allows works
    assert spec.camera.path is not None
    # and preview renders all the same, saying what it did
    st = make_preview(str(path), tmp_path / "p.png", views=1, width=48, height=36, mesh_options={"clearance": 1.5},
                      frames_per_sequence=60)
    assert (tmp_path / "p.png").stat().st_size > 0 and len(st.views) == 1
    assert st.notes and "allows about" in st.notes[0]
