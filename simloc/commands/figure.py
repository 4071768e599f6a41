"""simloc figure: figures drawn from a dataset (conv-depth: the paper's Fig. 2)."""

from __future__ import annotations

from simloc.commands._options import integer
from simloc.errors import SimlocError

NAME = "figure"
ORDER = 60
HELP = "draw figures from a dataset: conv-depth (raw vs 11x11-convolved depth and their point clouds)"


def add_arguments(p):
    p.add_argument("kind", choices=["conv-depth"], help="which figure")
    p.add_argument("--data", required=True, help="dataset folder (7-Scenes layout)")
    p.add_argument("--frame", default=None, help="SEQ/INDEX, e.g. 1/120 (default: the first frame of seq-01)")
    p.add_argument("--out", default=None, help="PNG file (default: <data>/figures/conv-depth.png)")
    p.add_argument("--kernel", type=integer(1, 101), default=11, help="convolution size, px (odd)")
    p.add_argument("--ideal", action="store_true", help="use the noise-free depth.ideal.png instead of depth.png")


def run(args) -> int:
    from pathlib import Path

    from simloc.sensors.figures import conv_depth_figure

    if args.kernel < 1 or args.kernel % 2 == 0:
        raise SimlocError(f"--kernel must be odd and positive, got {args.kernel}")
    out = args.out or str(Path(args.data) / "figures" / "conv-depth.png")
    r = conv_depth_figure(args.data, args.frame, out, kernel=args.kernel, use_ideal=args.ideal)
    print(f"wrote {r['out']} from {r['frame']}: {100 * r['smeared_fraction']:.1f} % of convolved points smeared")
    return 0
