"""Argument types shared by the ``host`` subcommands (argparse turns their errors into one line)."""

from __future__ import annotations

import argparse


def positive_number(text: str) -> float:
    """A number above 0, for durations, pressures and rates."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a number above 0, got {text!r}")
    return v
