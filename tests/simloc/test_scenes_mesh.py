"""Mesh files as scenes: trimesh primitives exported to OBJ, PLY and GLB render with their own
colours and exact depth; textures reach the atlas; --scale, --up, camera modes, volume narrowing
and look-at targets do what they say; closed meshes are solid in the free space; unreadable and
empty files give clear errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from PIL import Image

from simloc.errors import SimlocError
from simloc.render.trajectory import plan_sequence
from simloc.scene.build import build_scene
from simloc.scene.library import resolve_scene, scenes_dir
from simloc.scene.meshes import MeshFileError, load_mesh_file, scene_from_mesh_file
from tests.conftest import ROOT, run_main

RED = (200, 30, 30)


def _probe(args: dict) -> dict:
    p = subprocess.run([sys.executable, "-m", "tests.scenes_probe", json.dumps(args)], capture_output=True,
                       text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    box = trimesh.creation.box(extents=[1.0, 0.8, 0.6])
    box.apply_translation([0, 0, 0.3])
    box.visual.vertex_colors = np.tile([*RED, 255], (len(box.vertices), 1))
    for ext in ("obj", "ply", "glb"):
        box.export(d / f"box.{ext}")
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.4)
    img = np.zeros((32, 32, 3), np.uint8)
    img[:, :16] = (220, 20, 20)
    img[:, 16:] = (20, 20, 220)
    v = ball.vertices
    uv = np.c_[np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi) + 0.5, v[:, 2] / 0.8 + 0.5]
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(img),
                                              baseColorFactor=[255, 255, 255, 255])
    ball.visual = trimesh.visual.TextureVisuals(uv=uv, material=mat)
    ball.export(d / "ball.glb")
    room = trimesh.creation.box(extents=[4.0, 3.0, 2.5])  # a closed room shell, faces inward
    room.apply_translation([2.0, 1.5, 1.25])
    room.invert()
    table = trimesh.creation.box(extents=[1.0, 0.6, 0.75])
    table.apply_translation([2.0, 1.5, 0.375])
    trimesh.util.concatenate([room, table]).export(d / "room.ply")
    (d / "empty.obj").write_text("# nothing here\n")
    (d / "garbage.glb").write_bytes(b"glTF\x02\x00\x00\x00garbage")
    trimesh.PointCloud(np.random.default_rng(0).random((50, 3))).export(d / "points.ply")
    return d


@pytest.mark.parametrize("ext", ["obj", "ply", "glb"])
def test_trimesh_primitive_exports_render_as_scenes(meshes, ext):
    r = _probe({"mode": "mesh", "path": str(meshes / f"box.{ext}"), "views": 3, "size": [160, 120]})
    assert r["loaded_faces"] == 12
    for hit, col, dep in zip(r["hit"], r["colors"], r["depth"]):
        assert hit > 0.05  # the object is in view (the camera orbits it, looking in)
        # rendered depth = ray-cast depth of the same mesh at sampled pixels (z-buffer precision)
        assert dep["n_both"] > 10 and dep["median_abs"] < 2e-3
        assert dep["n_ray_only"] + dep["n_gl_only"] <= 0.05 * dep["n_both"] + 2
        # the file's vertex colour (red), times baked light, reaches the image
        assert col["red"] > 0.95, col
        assert 1.2 * col["mean"][1] < col["mean"][0] / 3
    # the orbit stays outside the box by the clearance (exact distance and the grid)
    assert r["mesh_distance_min"] >= 0.3 and r["grid_clearance_min"] >= 0.3


def test_textured_glb_reaches_the_atlas(meshes):
    r = _probe({"mode": "mesh", "path": str(meshes / "ball.glb"), "views": 3, "size": [160, 120]})
    red = np.mean([c["red"] for c in r["colors"]])
    blue = np.mean([c["blue"] for c in r["colors"]])
    assert red > 0.15 and blue > 0.15 and red + blue > 0.9, r["colors"]  # both halves of the texture


def test_scale_and_up_axis(meshes):
    b1 = build_scene(scene_from_mesh_file(meshes / "box.ply"), grid_pitch=0.1).bounds
    b2 = build_scene(scene_from_mesh_file(meshes / "box.ply", scale=2.0), grid_pitch=0.1).bounds
    np.testing.assert_allclose(b2, 2 * b1, atol=1e-5)
    np.testing.assert_allclose(np.ptp(b1, axis=0), [1.0, 0.8, 0.6], atol=1e-5)
    # glTF is y-up: auto turns the file's y into z; --up z keeps the file's axes
    g_auto = build_scene(scene_from_mesh_file(meshes / "box.glb"), grid_pitch=0.1).bounds
    g_z = build_scene(scene_from_mesh_file(meshes / "box.glb", up="z"), grid_pitch=0.1).bounds
    np.testing.assert_allclose(np.ptp(g_auto, axis=0), [1.0, 0.6, 0.8], atol=1e-5)
    np.testing.assert_allclose(np.ptp(g_z, axis=0), [1.0, 0.8, 0.6], atol=1e-5)


def test_closed_meshes_are_solid_and_the_camera_orbits_outside(meshes):
    built = build_scene(scene_from_mesh_file(meshes / "box.ply"))
    inside = np.array([[0, 0, 0.3], [0.3, 0.2, 0.2], [-0.4, -0.3, 0.5]])
    assert np.all(built.free.clearance_at(inside) == 0)
    assert built.spec.camera.view == "inward"
    T = plan_sequence(built, 0, 2, 200, seed=1)
    to_center = np.array([0, 0, 0.3]) - T[:, :3, 3]
    cosang = np.sum(T[:, :3, 2] * to_center, 1) / np.linalg.norm(to_center, axis=1)
    assert np.median(cosang) > np.cos(np.radians(30))  # looking at the object


def test_room_sized_mesh_walks_inside(meshes):
    spec = scene_from_mesh_file(meshes / "room.ply")
    cam = spec.camera
    assert cam.view == "outward" and "camera inside" in spec.description
    built = build_scene(spec)
    for k in range(2):
        T = plan_sequence(built, k, 2, 300, seed=0)
        P = T[:, :3, 3]
        assert np.all((P > [0, 0, 0]) & (P < [4.0, 3.0, 2.5]))  # inside the room shell
        assert built.free.clearance_at(P).min() >= 0.5 * cam.clearance
        _, dist, _ = trimesh.proximity.closest_point(built.collision, P[::10])
        assert dist.min() >= 0.5 * cam.clearance
    # an inward-facing closed shell is not solid: its interior stays free
    assert built.free.clearance_at(np.array([[1.0, 0.8, 1.5]]))[0] > 0.3
    # rendered views from inside: the shell closes every view, and the tour keeps the content mostly
    # beyond the depth camera's 0.8 m minimum range
    r = _probe({"mode": "mesh", "path": str(meshes / "room.ply"), "views": 6, "size": [96, 72]})
    assert min(r["hit"]) > 0.99 and np.median(r["valid"]) >= 0.8, r["valid"]


def test_volume_narrowing_and_look_at(meshes):
    vmin, vmax = (1.0, 0.5, 1.2), (3.0, 1.0, 1.6)
    spec = scene_from_mesh_file(meshes / "room.ply", volume_min=vmin, volume_max=vmax, look_at=[(2.0, 1.5, 0.75)])
    assert spec.camera.volume_min == vmin and spec.camera.volume_max == vmax
    built = build_scene(spec)
    T = plan_sequence(built, 0, 2, 300, seed=0)
    P = T[:, :3, 3]
    # inside the given volume, up to the planner's hand tremor added after clipping (millimetres)
    assert np.all((P >= np.array(vmin) - 0.02) & (P <= np.array(vmax) + 0.02))
    assert np.ptp(P[:, 0]) > 0.5 * (vmax[0] - vmin[0])  # and it uses the volume
    d = np.array([2.0, 1.5, 0.75]) - P
    cosang = np.sum(T[:, :3, 2] * d, 1) / np.linalg.norm(d, axis=1)
    assert np.median(cosang) > np.cos(np.radians(30))  # the table is the target
    # one corner alone narrows the automatic volume
    auto = scene_from_mesh_file(meshes / "room.ply").camera
    one = scene_from_mesh_file(meshes / "room.ply", volume_max=(2.5, 9, 9)).camera
    assert one.volume_max[0] == 2.5 and one.volume_max[1] == auto.volume_max[1]
    with pytest.raises(SimlocError, match="camera volume is empty"):
        scene_from_mesh_file(meshes / "room.ply", volume_min=(3, 3, 3), volume_max=(1, 1, 1))


def test_unreadable_and_empty_mesh_files_give_clear_errors(meshes):
    with pytest.raises(MeshFileError, match=r"empty\.obj: no triangles"):
        load_mesh_file(meshes / "empty.obj")
    with pytest.raises(MeshFileError, match=r"points\.ply: no triangles"):
        load_mesh_file(meshes / "points.ply")
    with pytest.raises(MeshFileError, match=r"garbage\.glb: cannot read mesh file"):
        load_mesh_file(meshes / "garbage.glb")
    with pytest.raises(SimlocError, match=r"missing\.stl: mesh file not found"):
        resolve_scene(str(meshes / "missing.stl"))
    p = run_main("render", "--scene", meshes / "empty.obj", "--frames", 4, "--out", meshes / "o", check=False)
    assert p.returncode == 2 and "empty.obj: no triangles" in p.stderr and "Traceback" not in p.stderr
    p = run_main("render", "--scene", "room", "--scale", 2, "--out", meshes / "o", check=False)
    assert p.returncode == 2 and "--scale: only for mesh-file scenes" in p.stderr


def test_mesh_object_in_a_scene_file(meshes, tmp_path):
    """A scene file can place a mesh file (with a transform) among primitives; a mesh with its own
    colours needs no material."""
    (tmp_path / "s.toml").write_text(f"""
name = "with_mesh"
[materials.floor]
texture = "noise"
[room]
size = [4, 4, 2.5]
floor = "floor"
ceiling = "floor"
walls = "floor"
[[objects]]
type = "mesh"
path = "{(meshes / 'box.ply').as_posix()}"
position = [2, 2, 0]
yaw_deg = 90
scale = 0.5
[camera]
volume_min = [0.5, 0.5, 1.0]
volume_max = [3.5, 3.5, 1.8]
""")
    built = build_scene(resolve_scene(str(tmp_path / "s.toml")))
    # the box (0.5 x 0.4 x 0.3 after scale, turned 90 deg) is solid at its new place
    assert built.free.clearance_at(np.array([[2.0, 2.0, 0.1]]))[0] == 0
    assert built.free.clearance_at(np.array([[2.0, 2.0, 0.5]]))[0] > 0.1
    v = built.collision.vertices
    box = v[(v[:, 2] > 0.01) & (v[:, 2] < 1.0) & (np.linalg.norm(v[:, :2] - 2.0, axis=1) < 0.5)]
    np.testing.assert_allclose(np.ptp(box[:, :2], axis=0), [0.4, 0.5], atol=1e-5)  # x and y swapped
    np.testing.assert_allclose(box[:, 2].max(), 0.3, atol=1e-5)


def test_shared_textures_take_one_atlas_chart_and_degenerate_files_fail(tmp_path):
    img = Image.fromarray((np.random.default_rng(0).random((64, 64, 3)) * 255).astype(np.uint8))
    sc = trimesh.Scene()
    for k in range(5):
        b = trimesh.creation.box(extents=[0.3, 0.3, 0.3])
        b.apply_translation([k * 0.5, 0, 0.15])
        b.visual = trimesh.visual.TextureVisuals(uv=np.random.default_rng(k).random((len(b.vertices), 2)), image=img)
        sc.add_geometry(b)
    sc.export(tmp_path / "multi.glb")
    atlas = build_scene(resolve_scene(str(tmp_path / "multi.glb")), grid_pitch=0.1).geometry.atlas
    assert atlas.shape[0] == 64 + 2 * 3  # five meshes, one 64 px image (plus its 3 px border)
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    with pytest.raises(MeshFileError, match=r"flat\.obj: every triangle of the file has zero area"):
        load_mesh_file(tmp_path / "flat.obj")


def test_a_process_builds_a_scene_once_and_again_when_its_files_change(meshes, tmp_path):
    """build_scene hands every caller of the same scene the same, read-only BuiltScene, and builds
    again when what it reads changed: the same mesh path rewritten, an edited scene file."""
    import shutil

    from simloc.scene import build

    ply = tmp_path / "box.ply"
    shutil.copy(meshes / "box.ply", ply)
    first = build_scene(resolve_scene(str(ply)), grid_pitch=0.1)
    assert build_scene(resolve_scene(str(ply)), grid_pitch=0.1) is first
    for a in (first.geometry.positions, first.geometry.atlas, first.free.clearance):
        with pytest.raises(ValueError, match="read-only"):
            a.flat[0] = 0
    moved = trimesh.load(ply, process=False)
    moved.apply_translation([0.5, 0.0, 0.0])
    moved.export(ply)  # same path, other vertices
    again = build_scene(resolve_scene(str(ply)), grid_pitch=0.1)
    assert again is not first
    np.testing.assert_allclose(again.bounds - first.bounds, [[0.5, 0, 0], [0.5, 0, 0]], atol=1e-5)
    assert build_scene(resolve_scene(str(ply)), grid_pitch=0.2) is not again  # other settings

    toml = tmp_path / "room.toml"
    toml.write_text((scenes_dir() / "room.toml").read_text())
    a = build_scene(resolve_scene(str(toml)))
    toml.write_text(toml.read_text().replace("color = [0.82, 0.80, 0.74]", "color = [0.20, 0.80, 0.74]", 1))
    b = build_scene(resolve_scene(str(toml)))
    assert b is not a and not np.array_equal(a.geometry.atlas, b.geometry.atlas)
    assert len(build._BUILT) <= build.BUILD_CACHE
