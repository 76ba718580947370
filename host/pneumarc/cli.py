"""`host`: the PneumaRC command line, in the esptool manner.

Each package's `cli` module (COMMAND_MODULES) exposes `register(subparsers)`, adding the parsers
of its commands with `set_defaults(func=...)`; the function receives the parsed arguments and
returns an exit code. A PneumaError anywhere becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from pneumarc import __version__
from pneumarc.errors import PneumaError

# Modules that provide subcommands; each has register(subparsers).
COMMAND_MODULES = (
    "pneumarc.record.cli",
    "pneumarc.sim.cli",
    "pneumarc.importer.cli",
    "pneumarc.train.cli",
    "pneumarc.flash.cli",
    "pneumarc.study.cli",
    "pneumarc.bench.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="host", description="PneumaRC host: the rig, real or virtual.")
    parser.add_argument("--version", action="version", version=f"host {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except PneumaError as e:
        print(f"host {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"host {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
