"""Subcommands of `simloc`; see simloc/cli.py for the protocol each module follows."""
