"""The kinect_v1 depth model on a box in front of a wall: noise, quantisation and the IR shadow.

    .venv/bin/python examples/kinect_v1_box.py
"""

import numpy as np

from simloc.sensors.kinect_v1 import DEPTH_EFFECTS, KinectV1Params, nguyen_axial_sigma, shadow_width_px, simulate
from simloc.sensors.synthetic import K_KINECT, box_on_wall

z_box, z_wall = 1.5, 3.0
ideal = box_on_wall(z_box, z_wall, box=(160, 320, 260, 400))
depth = simulate(ideal, K_KINECT, KinectV1Params(), np.random.default_rng(0))

wall = (ideal == z_wall) & (depth > 0)
wall[130:350] = False  # rows away from the box and its shadow
err = depth[wall] - ideal[wall]
print(f"wall at {z_wall} m: error std {1e3 * err.std():.1f} mm (Nguyen: {1e3 * nguyen_axial_sigma(z_wall):.1f} mm)")
levels = np.unique(depth[wall])
print(f"depth levels near {z_wall} m: {np.round(levels[:5], 4)} ... step {1e3 * np.median(np.diff(levels)):.1f} mm "
      f"(2.85e-3 z^2 = {2.85 * z_wall ** 2:.1f} mm)")

only_shadows = KinectV1Params(off=tuple(e for e in DEPTH_EFFECTS if e != "shadows"))
holes = simulate(ideal, K_KINECT, only_shadows, np.random.default_rng(0))[240] == 0
left = np.flatnonzero(holes[:260])
print(f"IR shadow on row 240: columns {left.min()}..{left.max()} ({left.size} px, predicted "
      f"{shadow_width_px(585.0, 0.075, z_box, z_wall):.1f} px), right of the box: {holes[400:].sum()} px")
print(f"invalid pixels with every effect: {100 * (depth == 0).mean():.1f} %")
