"""``host bench gain``: the reference-gauge procedure. At each set point the operator brings the
column to about that pressure and types the gauge's reading; the check averages each pouch's
counts, fits ``psi = gain * (counts - offset)`` per pouch by least squares, judges the gain, the
fitted zero and the residuals (:mod:`pneumarc.bench.limits`) and, with ``--store``, writes the fit
to the board's EEPROM record (README "Bench day"; the record: ``shared/eeprom_layout.md``).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict

import numpy as np

from pneumarc.bench.analysis import (
    MIN_LINEARITY_READINGS,
    POUCH_NAMES,
    GainFit,
    GainPoint,
    average_point,
    distinct_readings,
    fit_gain,
    fitted_calibration,
    gain_checks,
)
from pneumarc.bench.board_calibration import board_calibration, write_calibration
from pneumarc.bench.figures import gain_figure
from pneumarc.bench.operator import Ask, ask_while_alive
from pneumarc.bench.report import BenchReport, Figure, utc_now
from pneumarc.bench.session import EXIT_CODES, add_bench_arguments, collect, run_check
from pneumarc.bench.zero import non_negative
from pneumarc.calibration import POUCHES, Calibration
from pneumarc.cli_types import positive_number
from pneumarc.device import Device
from pneumarc.errors import PneumaError

DEFAULT_POINTS = (0.0, 1.0, 2.0, 3.0)
DEFAULT_SECONDS = 5.0
DEFAULT_SETTLE_S = 1.0
MAX_ASKS = 5
"""Answers at one prompt that are not a number before the check gives up."""


def reading_prompt(set_psi: float) -> str:
    return f"bring the column to about {set_psi:g} psi, let it settle, and type the gauge reading in psi: "


def enter_prompt(set_psi: float, reading: float) -> str:
    return (
        f"bring the column to about {set_psi:g} psi and let it settle (gauge {reading:g} psi, from --readings), "
        "then press Enter "
    )


def parse_reading(text: str) -> float:
    """A gauge reading typed at the prompt: a number, ``psi`` after it allowed."""
    t = text.strip().lower().removesuffix("psi").strip()
    try:
        v = float(t)
    except ValueError:
        raise PneumaError(f"expected the gauge reading in psi, got {text.strip()!r}") from None
    if not math.isfinite(v):
        raise PneumaError(f"expected the gauge reading in psi, got {text.strip()!r}")
    return v


def psi_list(text: str) -> tuple[float, ...]:
    """``0,1,2,3`` (psi) for --points and --readings."""
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected psi values separated by commas, got {text!r}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected psi values separated by commas, got {text!r}")
    return values


def check_arguments(args: argparse.Namespace) -> None:
    """One-line errors for set points and readings that cannot make a fit."""
    if len(set(args.points)) < 2:
        raise PneumaError(f"--points {','.join(f'{p:g}' for p in args.points)}: a line needs two set points or more")
    if args.readings is not None and len(args.readings) != len(args.points):
        raise PneumaError(f"--readings gives {len(args.readings)} readings for {len(args.points)} --points")


def gauge_reading(device: Device, ask: Ask | None, set_psi: float) -> float:
    """The operator's reading at ``set_psi``, asked again (saying why) until it is a number."""
    prompt = reading_prompt(set_psi)
    for _ in range(MAX_ASKS):
        try:
            return parse_reading(ask_while_alive(device, ask, prompt))
        except PneumaError as e:
            if "no answer at the prompt" in str(e):
                raise
            print(f"{e}; try again", file=sys.stderr)
    raise PneumaError(f"no gauge reading at {set_psi:g} psi after {MAX_ASKS} answers")


def measure(device: Device, args: argparse.Namespace, ask: Ask | None = None) -> tuple[BenchReport, Figure | None]:
    """The reference-gauge procedure on ``device``: readings from the operator (``ask``) or from
    ``args.readings``; per point ``args.seconds`` of counts after ``args.settle``; a fit per pouch,
    stored on the board with ``args.store`` after a PASS (or with ``args.force``)."""
    check_arguments(args)
    calibration, record = board_calibration(device)
    print(f"gain: the calibration in use is {calibration.source}", file=sys.stderr)
    if not device.stop_outputs(attempts=2):
        raise PneumaError("the board did not acknowledge stop: the gain check starts at zero outputs")
    points: list[GainPoint] = []
    for k, set_psi in enumerate(args.points):
        if args.readings is None:
            reading = gauge_reading(device, ask, set_psi)
        else:
            reading = args.readings[k]
            if not args.yes:
                ask_while_alive(device, ask, enter_prompt(set_psi, reading))
        tel = collect(device, args.seconds, settle_s=args.settle)
        stale = np.column_stack([tel.stale(i) for i in range(POUCHES)])
        point = average_point(set_psi, reading, tel.counts, stale)
        points.append(point)
        means = ", ".join(f"{n} {c:.1f}" for n, c in zip(POUCH_NAMES, point.mean_counts, strict=True))
        print(f"point {k + 1}/{len(args.points)}: gauge {reading:g} psi; mean counts {means}", file=sys.stderr)
    readings = [p.reading_psi for p in points]
    fits = [fit_gain(name, readings, [p.mean_counts[i] for p in points]) for i, name in enumerate(POUCH_NAMES)]
    report = BenchReport(
        "gain",
        gain_checks(points, fits, calibration if record is not None else None),
        data={
            "seconds": args.seconds,
            "settle_s": args.settle,
            "points": [asdict(p) for p in points],
            "fits": [
                {
                    **asdict(f),
                    "max_residual_psi": f.max_residual_psi,
                    "gain_error_pct": f.gain_error_pct,
                    "zero_vs_nominal_psi": f.zero_vs_nominal_psi,
                }
                for f in fits
            ],
            "calibration_in_use": calibration.to_dict(),
            "calibration_board": None if record is None else record.board(),
            "stored": None,
        },
    )
    if args.store:
        store(device, report, calibration, fits, force=args.force, readings=distinct_readings(points))
    return report, gain_figure(fits)


def refusal(report: BenchReport, readings: int) -> str | None:
    """Why the fit must not be stored without --force: the check failed, or too few distinct
    readings to check its linearity (its residuals SKIP); None when it may be."""
    if not report.passed:
        return "the gain check failed"
    if readings < MIN_LINEARITY_READINGS:
        return (
            f"{readings} distinct gauge readings: a line fits them exactly, so the sensors' linearity was never "
            f"checked (the residuals need {MIN_LINEARITY_READINGS} or more)"
        )
    return None


def store(
    device: Device,
    report: BenchReport,
    calibration: Calibration,
    fits: Sequence[GainFit],
    *,
    force: bool,
    readings: int,
) -> None:
    """Writes the fit to the board after a PASS with at least :data:`MIN_LINEARITY_READINGS`
    distinct ``readings`` (else only with ``force``); the record's serial and CRC go into
    ``report.data["stored"]``."""
    why = refusal(report, readings)
    if why is not None and not force:
        print(f"NOT STORED: {why} (--force stores it anyway)", file=sys.stderr)
        report.data["stored"] = {"refused": why}
        return
    when = utc_now()
    fitted = fitted_calibration(calibration, fits, f"bench gain fit of {when:%Y-%m-%d %H:%M:%S} UTC")
    stored = write_calibration(device, fitted, unix_s=int(when.timestamp()))
    report.data["stored"] = {**stored.board(), "forced": why is not None}
    report.board = device.info.to_metadata()
    print(f"stored on the board: calibration serial {stored.serial}, crc 0x{stored.crc:04X}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    return run_check(args, measure)


def register(checks: argparse._SubParsersAction) -> None:
    p = checks.add_parser(
        "gain",
        help="each pouch's gain against a reference gauge read at the prompt; --store writes the fit",
        description="The reference-gauge procedure: at each of --points the operator brings the column\n"
        "to about that pressure and types the gauge's reading (or --readings gives them); the\n"
        "counts of each pouch are averaged over --seconds and fitted, psi = gain * (counts - offset),\n"
        "by least squares; the gain against nominal, the fitted zero and the residuals are judged\n"
        "against pneumarc.bench.limits. --store writes the fit to the board's EEPROM after a PASS\n"
        "with 3 or more distinct readings (two fit any line: the residuals are not checked).",
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bench_arguments(p)
    p.add_argument(
        "--points",
        type=psi_list,
        default=DEFAULT_POINTS,
        metavar="PSI,...",
        help="the set points, in psi (default: 0,1,2,3)",
    )
    p.add_argument(
        "--readings",
        type=psi_list,
        default=None,
        metavar="PSI,...",
        help="the gauge's reading at each set point, in order: no typing, only Enter at each point (see --yes)",
    )
    p.add_argument(
        "--yes",
        action="store_true",
        help="with --readings: do not wait for Enter at each point (something else holds the set points)",
    )
    p.add_argument(
        "--seconds",
        type=positive_number,
        default=DEFAULT_SECONDS,
        metavar="N",
        help=f"device seconds of counts averaged per point (default: {DEFAULT_SECONDS:g})",
    )
    p.add_argument(
        "--settle",
        type=non_negative,
        default=DEFAULT_SETTLE_S,
        metavar="S",
        help=f"device seconds skipped after each answer before averaging (default: {DEFAULT_SETTLE_S:g})",
    )
    p.add_argument(
        "--store",
        action="store_true",
        help="after a PASS with 3 or more distinct readings, write the fit to the board's calibration record "
        "(serial: the previous one + 1)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="with --store: store the fit even when the check failed or its linearity was not checked",
    )
    p.set_defaults(func=run)
