"""Argument types shared by the ``host`` subcommands (argparse turns their errors into one line)."""

from __future__ import annotations

import argparse

from pneumarc.link import NO_RESET_LIMITS


def positive_number(text: str) -> float:
    """A number above 0, for durations, pressures and rates."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a number above 0, got {text!r}")
    return v


def add_port_arguments(parser: argparse.ArgumentParser, port_help: str) -> None:
    """``--port`` and ``--no-reset``, the same on every command that opens the board's port."""
    parser.add_argument("--port", help=port_help)
    parser.add_argument(
        "--no-reset",
        action="store_true",
        help="open the port without resetting the board (its DTR reset) where the OS allows; the "
        "firmware keeps running what it runs. " + " ".join(NO_RESET_LIMITS.split()),
    )
