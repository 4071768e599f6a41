"""Scene files: every shipped file parses; a mistake names the file, the key and what was expected;
new keys ([split] test_ids, [camera] view) are checked; template errors name the object."""

from __future__ import annotations

import numpy as np
import pytest

from simloc.errors import SimlocError
from simloc.scene.build import build_scene
from simloc.scene.library import scene_names, scene_path, scenes_dir
from simloc.scene.spec import SceneFileError, load_scene_file, parse_scene

ROOM = scenes_dir() / "room.toml"


def test_every_shipped_scene_file_parses_with_its_name():
    names = [n for n, _ in scene_names()]
    for n in ["room", "sim-chess", "sim-fire", "sim-heads", "sim-office", "sim-pumpkin", "sim-redkitchen",
              "sim-stairs"]:
        assert n in names
        spec = load_scene_file(scene_path(n))
        assert spec.name == n and spec.camera is not None and spec.room is not None
        assert all(o.material or o.materials for o in spec.objects)


# (replace this text of room.toml, with this, expect these fragments in the message)
MISTAKES = [
    ('color = [0.82, 0.80, 0.74]', 'color = "beige"', ["materials.paint.color", "expected a list of 3 numbers"]),
    ('color = [0.93, 0.93, 0.91]', 'color = [0.9, 0.9, 1.5]',
     ["materials.ceiling.color", "expected RGB values in [0, 1]"]),
    ('texture = "stripes"', 'texture = "zebra"', ["materials.wallpaper.texture", "unknown texture 'zebra'", "known:"]),
    ('size = [1.4, 0.7, 0.75]', 'size = [1.4, 0.7]', ["objects[0].size", "expected a list of 3 numbers"]),
    ('type = "table"', 'type = "tabel"', ["objects[0].type", "unknown object type 'tabel'", "known:"]),
    ('materials = { top = "walnut", legs = "metal" }', 'materials = { top = "walnut", legs = "steel" }',
     ["objects[0].materials.legs", "unknown material 'steel'", "defined:"]),
    ('clearance = 0.3', 'clearance = 0.3\nfov = 60', ["camera.fov", "unknown key", "known keys here"]),
    ('speed = [0.15, 0.4]', 'speed = [0.4, 0.15]', ["camera.speed", "expected [min, max]"]),
    ('focus_distance = 2.0', 'focus_distance = 2.0\nview = "sideways"', ["camera.view", "expected one of outward"]),
    ('frames_per_sequence = 1000', 'frames_per_sequence = 1000\ntest_ids = [1, 9]',
     ["split.test_ids", "expected 2 distinct sequence numbers in 1..6"]),
    ('test_sequences = 2 ', 'test_sequences = 6 ', ["split.test_sequences", "must be between 1 and sequences - 1"]),
    ('volume_max = [3.1, 4.0, 1.8]', 'volume_max = [0.5, 4.0, 1.8]', ["camera.volume_max", "must exceed volume_min"]),
    ('walls = ["wallpaper", "paint", "plaster", "paint"]', 'walls = ["paint", "paint"]', ["room.walls", "expected"]),
    ('seed = 7', 'seed = "seven"', ["key 'seed'", "expected an integer"]),
    ('[lighting]', '[lighting]\nsun = 1', ["lighting.sun", "unknown key"]),
    ('name = "room"', 'name = "room"\n[broken', ["not valid TOML"]),
]


@pytest.mark.parametrize("old,new,fragments", MISTAKES, ids=[m[2][0] for m in MISTAKES])
def test_scene_file_mistakes_name_file_key_and_expectation(tmp_path, old, new, fragments):
    text = ROOM.read_text()
    assert text.count(old) >= 1, old
    bad = tmp_path / "my_scene.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(SceneFileError) as e:
        load_scene_file(bad)
    msg = str(e.value)
    assert str(bad) in msg, msg
    for f in fragments:
        assert f in msg, (f, msg)


def test_missing_file_and_template_errors():
    with pytest.raises(SceneFileError, match=r"nowhere\.toml: scene file not found"):
        load_scene_file("nowhere.toml")
    spec = parse_scene({
        "name": "s", "materials": {"m": {"texture": "plain"}},
        "room": {"size": [3, 3, 3], "floor": "m", "ceiling": "m", "walls": "m"},
        "objects": [{"type": "stairs", "name": "flight", "size": [1, 2, 1], "options": {"steps": 0}, "material": "m"}],
    }, "stairs.toml")
    with pytest.raises(SimlocError, match=r"stairs\.toml: object 'flight': stairs: steps must be at least 1"):
        build_scene(spec)
    with pytest.raises(SceneFileError, match=r"objects\[0\]\.path.*missing"):
        parse_scene({"name": "s", "materials": {}, "objects": [{"type": "mesh"}]}, "m.toml")


def test_material_seed_changes_only_its_own_texels():
    spec = load_scene_file(ROOM)
    a = build_scene(spec, texel_scale=0.2).geometry.atlas
    spec.materials["canvas"].seed = spec.seed  # the default is the scene's seed: same bytes
    assert np.array_equal(build_scene(spec, texel_scale=0.2).geometry.atlas, a)
    spec.materials["canvas"].seed = 99
    changed = (build_scene(spec, texel_scale=0.2).geometry.atlas != a).any(axis=2)
    assert 0 < changed.mean() < 0.05  # the pictures' charts only
