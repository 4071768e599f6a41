"""`--format tum`: the TUM RGB-D layout, one folder per sequence, as evo and TUM's
`associate.py` / `evaluate_ate.py` read it.

```
OUT/groundtruth.txt                 every exported frame (all sequences), for `evo_ape tum`
OUT/seq-01/
  rgb/10000.000000.png              the colour image (its timestamp as the name)
  depth/10000.000000.png            depth registered to colour, uint16 at 5000 per metre, 0 = invalid
  rgb.txt, depth.txt                '# timestamp filename' lists
  groundtruth.txt                   'timestamp tx ty tz qx qy qz qw', colour camera-to-world
  associations.txt                  'timestamp rgb/... timestamp depth/...' (associate.py's output)
```
Timestamps: `10000 * sequence + index / fps` seconds (simloc.format.tum), fps from manifest.json
(30 without one), so the sequences of one split never share a timestamp.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simloc.dataset.export.base import Exporter, depth_png_bytes, register, write_bytes
from simloc.dataset.export.source import ExportFrame
from simloc.format import atomic_write_text, sequence_dir_name
from simloc.format.tum import format_tum

TUM_DEPTH_SCALE = 5000.0  # depth PNG units per metre in TUM RGB-D


def stamp(frame: ExportFrame) -> str:
    return f"{frame.timestamp:.6f}"


@register
class TumExporter(Exporter):
    name = "tum"
    needs_depth = True
    summary = "TUM RGB-D layout: per sequence rgb/, depth/ (5000/m), rgb.txt, depth.txt, groundtruth.txt"

    def entries(self, src):
        return ("groundtruth.txt", *dict.fromkeys(sequence_dir_name(f.ref.sequence) for f in src.frames))

    def _dir(self, out: Path, frame: ExportFrame) -> Path:
        return out / sequence_dir_name(frame.ref.sequence)

    def done_path(self, out, src, frame):
        return self._dir(out, frame) / "depth" / f"{stamp(frame)}.png"

    def write_frame(self, out, src, frame):
        d = self._dir(out, frame)
        write_bytes(d / "rgb" / f"{stamp(frame)}{frame.color_suffix}", src.color_bytes(frame))
        write_bytes(self.done_path(out, src, frame), depth_png_bytes(src.depth(frame), TUM_DEPTH_SCALE))

    def finish(self, out, src, records):
        by_seq: dict[int, list[ExportFrame]] = {}
        for f in src.frames:
            by_seq.setdefault(f.ref.sequence, []).append(f)
        every_t, every_T = [], []
        for seq, frames in by_seq.items():
            d = out / sequence_dir_name(seq)
            ts = [stamp(f) for f in frames]
            rgb = [f"rgb/{t}{f.color_suffix}" for t, f in zip(ts, frames)]
            dep = [f"depth/{t}.png" for t in ts]
            head = f"# file: '{src.root.name}/{sequence_dir_name(seq)}' (simloc export)\n# timestamp filename\n"
            atomic_write_text(d / "rgb.txt", "# color images\n" + head + "".join(f"{t} {r}\n" for t, r in zip(ts, rgb)))
            atomic_write_text(d / "depth.txt", "# depth maps\n" + head + "".join(f"{t} {p}\n" for t, p in zip(ts, dep)))
            atomic_write_text(d / "associations.txt",
                              "".join(f"{t} {r} {t} {p}\n" for t, r, p in zip(ts, rgb, dep)))
            T = np.stack([src.T_world_color(f) for f in frames])
            t = np.array([f.timestamp for f in frames])
            atomic_write_text(d / "groundtruth.txt", "# ground truth trajectory (colour camera)\n" + format_tum(t, T))
            every_t.append(t)
            every_T.append(T)
        atomic_write_text(out / "groundtruth.txt", "# ground truth trajectory (colour camera), every exported "
                          "sequence\n" + format_tum(np.concatenate(every_t), np.concatenate(every_T)))
        return {"depth_scale": TUM_DEPTH_SCALE, "timestamps": "10000 * sequence + index / fps", "fps": src.fps}
