"""simloc info: summarise a dataset folder."""

from __future__ import annotations

import json

NAME = "info"
ORDER = 30
HELP = "summarise a dataset: sequences, frames, valid-depth fraction, extent of the poses"


def add_arguments(p):
    p.add_argument("dir", help="dataset folder (7-Scenes layout)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def run(args) -> int:
    from simloc.dataset.info import format_summary, summarize

    s = summarize(args.dir)
    print(json.dumps(s, indent=2) if args.json else format_summary(s))
    return 0
