"""The `simloc` command line: one subcommand per module in `simloc.commands`.

Each command module defines NAME, HELP, `add_arguments(parser)` and `run(args) -> int`.
Errors that users can cause (`SimlocError` and its subclasses, `OSError`) end in one clear
message and exit status 2 (set SIMLOC_DEBUG=1 to see the traceback); anything else is a bug
and shows its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

import simloc
import simloc.commands
from simloc.errors import SimlocError
from simloc.format.progress import progress_mode


def _command_modules():
    mods = []
    for info in pkgutil.iter_modules(simloc.commands.__path__):
        if info.name.startswith("_") or info.name == "cli":
            continue
        mods.append(importlib.import_module(f"simloc.commands.{info.name}"))
    return sorted(mods, key=lambda m: getattr(m, "ORDER", 100))


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line that names the flag (`simloc render: error: argument --frames: ...`)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="simloc",
        description="Render synthetic RGB-D relocalisation datasets in the 7-Scenes layout.",
    )
    parser.add_argument("--version", action="version", version=f"simloc {simloc.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for mod in _command_modules():
        p = sub.add_parser(
            mod.NAME,
            help=mod.HELP,
            description=getattr(mod, "DESCRIPTION", mod.HELP),
            formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        )
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        progress_mode()  # a bad SIMLOC_PROGRESS is refused before any work
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("simloc: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (SimlocError, OSError) as e:
        if os.environ.get("SIMLOC_DEBUG"):
            raise
        print(f"simloc {args.command}: error: {_message(e)}", file=sys.stderr)
        return 2


def _message(e: BaseException) -> str:
    """One line: an OSError as 'PATH: what went wrong', so a full disk names the file."""
    if isinstance(e, OSError) and not isinstance(e, SimlocError) and e.strerror:
        where = f"{e.filename}: " if e.filename else ""
        return f"{where}{e.strerror}" + (f" (-> {e.filename2})" if e.filename2 else "")
    return " ".join(str(e).split("\n")) if "\n" in str(e) else str(e)


if __name__ == "__main__":
    sys.exit(main())
