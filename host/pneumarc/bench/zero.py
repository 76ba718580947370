"""``host bench zero``: with the sensing column vented, each pouch's zero offset (counts and psi,
against the calibration in use), noise and drift over N seconds at zero outputs, held to
:mod:`pneumarc.bench.limits` (README "Bench day"). The numbers: :mod:`pneumarc.bench.analysis`.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict

import numpy as np

from pneumarc.bench.analysis import analyse_zero, zero_checks
from pneumarc.bench.board_calibration import board_calibration
from pneumarc.bench.figures import zero_figure
from pneumarc.bench.operator import Ask, ask_while_alive
from pneumarc.bench.report import BenchReport, Figure
from pneumarc.bench.session import EXIT_CODES, add_bench_arguments, collect, run_check
from pneumarc.calibration import POUCHES
from pneumarc.cli_types import positive_number
from pneumarc.device import Device
from pneumarc.errors import PneumaError

PROMPT = "vent the sensing column (open every pouch to the room), then press Enter "
DEFAULT_SECONDS = 10.0
DEFAULT_SETTLE_S = 1.0


def non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"expected a number of 0 or more, got {text!r}")
    return v


def measure(device: Device, args: argparse.Namespace, ask: Ask | None = None) -> tuple[BenchReport, Figure | None]:
    """The zero check on ``device``: asks the operator to vent (unless ``args.yes``), zeroes the
    outputs, collects ``args.seconds`` of telemetry after ``args.settle`` and judges each pouch."""
    calibration, record = board_calibration(device)
    if record is None:
        print(f"WARNING: zero against the nominal calibration ({calibration.source})", file=sys.stderr)
    else:
        print(f"zero against {calibration.source}", file=sys.stderr)
    if not device.stop_outputs(attempts=2):
        raise PneumaError("the board did not acknowledge stop: the zero needs its outputs at zero")
    if not args.yes:
        ask_while_alive(device, ask, PROMPT)
    tel = collect(device, args.seconds, settle_s=args.settle)
    stale = np.column_stack([tel.stale(i) for i in range(POUCHES)])
    pouches = analyse_zero(tel.t_s, tel.counts, stale, calibration)
    report = BenchReport(
        "zero",
        zero_checks(pouches, calibration.source),
        data={
            "seconds": args.seconds,
            "settle_s": args.settle,
            "frames": len(tel.t_s),
            "calibration": calibration.to_dict(),
            "calibration_board": None if record is None else record.board(),
            "pouches": [asdict(p) for p in pouches],
        },
    )
    return report, zero_figure(tel.t_s, tel.counts, stale, calibration, pouches)


def run(args: argparse.Namespace) -> int:
    return run_check(args, measure)


def register(checks: argparse._SubParsersAction) -> None:
    p = checks.add_parser(
        "zero",
        help="with the column vented: each pouch's zero offset, noise and drift",
        description="With the sensing column vented and the outputs at zero, each pouch's zero offset\n"
        "(counts and psi, against the board's calibration record, else the nominal line), its\n"
        "noise (SD about the drift line) and drift (psi/min) over --seconds, against the limits\n"
        "of pneumarc.bench.limits; a report JSON and a PNG of each pouch's pressure.",
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bench_arguments(p)
    p.add_argument(
        "--seconds",
        type=positive_number,
        default=DEFAULT_SECONDS,
        metavar="N",
        help=f"device seconds of telemetry to judge (default: {DEFAULT_SECONDS:g})",
    )
    p.add_argument(
        "--settle",
        type=non_negative,
        default=DEFAULT_SETTLE_S,
        metavar="S",
        help=f"device seconds to let the column settle before that (default: {DEFAULT_SETTLE_S:g})",
    )
    p.add_argument("--yes", action="store_true", help="the column is vented already: do not ask")
    p.set_defaults(func=run)
