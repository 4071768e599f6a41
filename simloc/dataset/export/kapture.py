"""`--format kapture`: the kapture 1.1 layout *with depth maps* (kapture's own 7-Scenes import
drops them), one kapture per split, as `kapture.io.csv.kapture_from_dir` reads it.

```
OUT/mapping/  (the train split; OUT/query/ the test split)
  sensors/sensors.txt        kinect_color (camera) and kinect_depth (depth), PINHOLE W H fx fy cx cy
  sensors/rigs.txt           rig 'kinect': kinect_depth at its origin, kinect_color at T_color_depth
  sensors/trajectories.txt   timestamp, kinect, qw qx qy qz tx ty tz: world-to-rig (the depth camera)
  sensors/records_camera.txt timestamp, kinect_color, seq-01/frame-000000.color.png
  sensors/records_depth.txt  timestamp, kinect_depth, seq-01/frame-000000.depth
  sensors/records_data/seq-01/frame-000000.color.png   the colour image, as it is in the dataset
  sensors/records_data/seq-01/frame-000000.depth       the depth camera's depth, raw float32 metres (H x W), 0 = invalid
```
kapture keeps the rig, so depth stays in the depth camera (not registered) and every pose is the
dataset's own. Timestamps are integers: the frame's TUM timestamp (simloc.format.tum) in microseconds.
"""

from __future__ import annotations

import numpy as np

from simloc.dataset.export.base import Exporter, register, write_bytes
from simloc.dataset.export.source import ExportFrame
from simloc.format import atomic_write_text
from simloc.geometry import invert_rigid, rotation_to_quaternion

HEADER = "# kapture format: 1.1\n"
PARTS = {"train": "mapping", "test": "query"}
RIG, COLOR, DEPTH = "kinect", "kinect_color", "kinect_depth"


def kapture_timestamp(frame: ExportFrame) -> int:
    return int(round(frame.timestamp * 1e6))


def pose_fields(T: np.ndarray) -> str:
    """'qw, qx, qy, qz, tx, ty, tz' of a 4x4 transform."""
    T = np.asarray(T, np.float64)
    q = rotation_to_quaternion(T[:3, :3])
    return ", ".join(f"{v:.12g}" for v in (*q, *T[:3, 3]))


@register
class KaptureExporter(Exporter):
    name = "kapture"
    summary = "kapture 1.1: mapping/ (train) and query/ (test), rig, trajectories, images and depth maps"

    def entries(self, src):
        return tuple(dict.fromkeys(PARTS[f.split] for f in src.frames))

    def _data(self, out, frame):
        return out / PARTS[frame.split] / "sensors" / "records_data"

    def done_path(self, out, src, frame):
        return self._data(out, frame) / f"{frame.ref.name}.color{frame.color_suffix}"

    def write_frame(self, out, src, frame):
        if src.has_depth:
            depth = np.ascontiguousarray(src.raw_depth(frame), dtype="<f4")
            write_bytes(self._data(out, frame) / f"{frame.ref.name}.depth", depth.tobytes())
        write_bytes(self.done_path(out, src, frame), src.color_bytes(frame))

    def finish(self, out, src, records):
        (w, h), c, d = src.size, src.rig.color, src.rig.depth
        for split, part in PARTS.items():
            frames = [f for f in src.frames if f.split == split]
            if not frames:
                continue
            s = out / part / "sensors"
            s.mkdir(parents=True, exist_ok=True)
            atomic_write_text(s / "sensors.txt", HEADER + "# sensor_id, name, sensor_type, [sensor_params]+\n"
                              f"{COLOR}, kinect colour camera, camera, PINHOLE, {w}, {h}, "
                              f"{c.fx:.12g}, {c.fy:.12g}, {c.cx:.12g}, {c.cy:.12g}\n"
                              + (f"{DEPTH}, kinect depth camera, depth, PINHOLE, {w}, {h}, "
                                 f"{d.fx:.12g}, {d.fy:.12g}, {d.cx:.12g}, {d.cy:.12g}\n" if src.has_depth else ""))
            atomic_write_text(s / "rigs.txt", HEADER + "# rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz\n"
                              + (f"{RIG}, {DEPTH}, {pose_fields(np.eye(4))}\n" if src.has_depth else "")
                              + f"{RIG}, {COLOR}, {pose_fields(np.asarray(src.rig.T_color_depth))}\n")
            atomic_write_text(s / "trajectories.txt", HEADER + "# timestamp, device_id, qw, qx, qy, qz, tx, ty, tz\n"
                              + "".join(f"{kapture_timestamp(f)}, {RIG}, "
                                        f"{pose_fields(invert_rigid(src.T_world_depth(f)))}\n" for f in frames))
            atomic_write_text(s / "records_camera.txt", HEADER + "# timestamp, device_id, image_path\n"
                              + "".join(f"{kapture_timestamp(f)}, {COLOR}, {f.ref.name}.color{f.color_suffix}\n"
                                        for f in frames))
            if src.has_depth:
                atomic_write_text(s / "records_depth.txt", HEADER + "# timestamp, device_id, depth_map_path\n"
                                  + "".join(f"{kapture_timestamp(f)}, {DEPTH}, {f.ref.name}.depth\n" for f in frames))
        return {"depth": "depth camera, raw float32 metres" if src.has_depth else "none"}
