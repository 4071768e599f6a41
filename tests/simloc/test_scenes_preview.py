"""simloc preview: writes a contact sheet (RGB, depth, top view) and reports what it measured."""

from __future__ import annotations

import re

import cv2
import numpy as np
import trimesh

from tests.conftest import run_main


def test_preview_writes_a_contact_sheet(tmp_path):
    out = tmp_path / "heads.png"
    p = run_main("preview", "--scene", "sim-heads", "--views", 2, "--width", 96, "--height", 72, "--out", out)
    m = re.search(r"wrote .*heads\.png: 2 views of sim-heads \(depth in range: (\d+)%, (\d+)%\); 2 sequences, "
                  r"min clearance ([\d.]+) m", p.stdout)
    assert m, p.stdout
    assert min(int(m.group(1)), int(m.group(2))) >= 50 and float(m.group(3)) >= 0.15
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 300 and img.shape[1] > 600
    # not blank: rendered views and the colour-mapped depth bring many distinct colours
    assert len(np.unique(img.reshape(-1, 3) // 8, axis=0)) > 200


def test_preview_of_a_mesh_file(tmp_path):
    box = trimesh.creation.box(extents=[0.6, 0.6, 0.6])
    box.apply_translation([0, 0, 0.3])
    box.export(tmp_path / "cube.stl")
    p = run_main("preview", "--scene", tmp_path / "cube.stl", "--views", 1, "--width", 64, "--height", 48,
                "--out", tmp_path / "cube.png", "--camera-mode", "outside")
    assert "1 view of cube" in p.stdout and (tmp_path / "cube.png").is_file()
