"""The complete scene-file example of docs/scenes.md parses, builds and plans trajectories in free space."""

from __future__ import annotations

import re

import numpy as np
import trimesh

from simloc.render.trajectory import plan_sequence
from simloc.scene.build import build_scene
from simloc.scene.spec import load_scene_file
from tests.conftest import ROOT


def test_docs_scene_file_example_builds(tmp_path):
    text = (ROOT / "docs" / "scenes.md").read_text()
    section = text[text.index("## Scene files"):]
    example = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    (tmp_path / "meshes").mkdir()
    chair = trimesh.creation.box(extents=[45.0, 45.0, 90.0])  # centimetres, as the example's scale says
    chair.apply_translation([0, 0, 45.0])
    chair.export(tmp_path / "meshes" / "chair.obj")
    (tmp_path / "my_study.toml").write_text(example)
    spec = load_scene_file(tmp_path / "my_study.toml")
    assert spec.name == "my_study" and spec.test_ids == [3] and spec.camera.view == "outward"
    assert [o.type for o in spec.objects] == ["table", "monitor", "shelf", "picture", "mesh"]
    assert spec.materials["screen"].ir_absorbing and spec.materials["screen"].specular
    assert spec.materials["paper"].seed == 11 and spec.materials["oak"].seed is None
    built = build_scene(spec)
    # the scanned chair, scaled from cm to m and turned, is solid where it stands
    assert built.free.clearance_at(np.array([[1.7, 3.0, 0.45]]))[0] == 0
    for k in range(spec.sequences):
        T = plan_sequence(built, k, spec.sequences, 300, seed=0)
        assert built.free.clearance_at(T[:, :3, 3]).min() >= 0.5 * spec.camera.clearance
