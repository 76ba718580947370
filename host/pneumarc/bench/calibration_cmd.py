"""``host bench calibration --show | --reset | --export FILE | --import FILE``: the sensor calibration
record in the board's EEPROM (``shared/eeprom_layout.md``), through :mod:`pneumarc.bench.board_calibration`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pneumarc.bench import board_calibration as _board
from pneumarc.bench.operator import ask_while_alive
from pneumarc.bench.report import BenchReport, Check, Figure, format_table
from pneumarc.bench.session import EXIT_CODES, add_bench_arguments, run_check
from pneumarc.calibration import Calibration
from pneumarc.device import Device
from pneumarc.errors import PneumaError

HELP = """\
The sensor calibration stored on the board (its EEPROM: shared/eeprom_layout.md), which turns each
channel's ADC counts into psi (psi = gain * (counts - offset); P1..P5 the pouches, S2..S4 the
segment sensors). One of:
  --show         print the record per channel: fitted, or nominal (not fitted, or no valid record);
  --reset        erase it (asks first unless --yes): the host then uses the nominal calibration;
  --export FILE  write it as JSON: the calibration the host uses (as in a trial's metadata), the
                 board's status, serial, date and CRC, and the channels as stored;
  --import FILE  store the fitted channels of such a file (or of a trial's metadata, or a flash.json)
                 on this board, with the next serial and the file's fit date (asks first unless --yes).
The record's status is a row of its own: valid PASS; missing (none stored) SKIP, the host uses the
nominal numbers; corrupt or unsupported_version FAIL: a record was there and cannot be trusted."""

Ask = Callable[[str], str]
"""Shows a prompt, returns the operator's line (None: the terminal's, :func:`ask_while_alive`'s own)."""


def confirmed(device: Device, ask: Ask | None, question: str) -> bool:
    """``question [y/N]`` answered yes, asked through :func:`ask_while_alive`, so the board is kept
    alive (its watchdog would trip and its telemetry pile up while the operator thinks). No
    answer (the end of input, or the link lost meanwhile) is a PneumaError: nothing was written."""
    try:
        answer = ask_while_alive(device, ask, f"{question} [y/N] ")
    except PneumaError as e:
        raise PneumaError(f"not confirmed ({e}): the record is as it was") from None
    return answer.strip().lower() in ("y", "yes")


def record_checks(record: _board.BoardRecord) -> list[Check]:
    """The record's status (valid PASS, missing SKIP, corrupt/unsupported FAIL), then per channel
    fitted (PASS) or nominal (SKIP) with the numbers the host uses."""
    used = record.calibration()
    verdict = "PASS" if record.valid else ("SKIP" if record.status == "missing" else "FAIL")
    note = record.source() if record.valid else "the host uses the NOMINAL calibration"
    checks = [Check("record", "status", record.status, "", verdict, note=note)]  # type: ignore[arg-type]
    for c in record.channels:
        offset, gain = used.channel(c.channel)
        fitted = record.valid and c.fitted
        why = "" if fitted else (" (not fitted)" if record.valid else f" (record {record.status})")
        checks.append(
            Check(
                c.name,
                "calibration",
                "fitted" if fitted else "nominal",
                "",
                "PASS" if fitted else "SKIP",
                note=f"offset {offset:.3f} counts, gain {gain * 1e3:.6f} mpsi/count{why}",
            )
        )
    return checks


def channel_table(record: _board.BoardRecord) -> str:
    """The record per channel: what the host uses, and what the EEPROM holds."""
    used = record.calibration()
    rows = [("channel", "used", "offset (counts)", "gain (mpsi/count)", "stored offset_mcounts", "stored gain_npsi")]
    for c in record.channels:
        offset, gain = used.channel(c.channel)
        rows.append(
            (
                c.name,
                "fitted" if record.valid and c.fitted else "nominal",
                f"{offset:.3f}",
                f"{gain * 1e3:.6f}",
                str(c.offset_mcounts),
                str(c.gain_npsi_per_count),
            )
        )
    head = (
        f"calibration: {record.source()}"
        if record.valid
        else f"WARNING: calibration: board record {record.status}: the host uses the NOMINAL calibration"
    )
    return head + "\n" + format_table(rows)


def load_calibration_file(path: Path) -> tuple[Calibration, int | None]:
    """A calibration from an export (its ``board`` names the fit date), or from a trial's metadata or
    a ``flash.json`` (their ``calibration``, the date in their top-level ``calibration_board``:
    ``record/session.py``), with that date when the record it names was valid (else None)."""
    try:
        data: Any = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise PneumaError(f"--import {path}: {getattr(e, 'strerror', None) or e}") from e
    board: Any = None
    if isinstance(data, dict) and isinstance(data.get("calibration"), dict):
        board = data.get("calibration_board")
        data = data["calibration"]
    if not isinstance(data, dict):
        raise PneumaError(f"--import {path}: expected a JSON object (host bench calibration --export writes one)")
    if not isinstance(board, dict):
        board = data.get("board")
    board = board if isinstance(board, dict) else {}
    fields = {k: v for k, v in data.items() if k not in ("board", "stored")}
    try:
        cal = Calibration.from_dict(fields)
    except PneumaError as e:
        raise PneumaError(f"--import {path}: {e}") from None
    unix_s = board.get("unix_s") if board.get("status") == "valid" else None
    dated = isinstance(unix_s, int) and not isinstance(unix_s, bool) and unix_s > 0
    return cal, unix_s if dated else None


def measure_with(ask: Ask | None = None) -> Callable[[Device, argparse.Namespace], tuple[BenchReport, Figure | None]]:
    """The check, its --reset and --import questions answered by ``ask`` (None: at the terminal)."""

    def measure(device: Device, args: argparse.Namespace) -> tuple[BenchReport, Figure | None]:
        record = _board.read_record(device)
        action = "show"
        if args.reset:
            action = "reset"
            what = f"serial {record.serial}" if record.valid else f"status {record.status}"
            question = f"erase the calibration record ({what}) of the board on {device.url}?"
            if not args.yes and not confirmed(device, ask, question):
                raise PneumaError("not confirmed: the record is as it was (--yes skips the question)")
            record = _board.erase_calibration(device)
        elif args.import_file is not None:
            action = "import"
            cal, unix_s = load_calibration_file(args.import_file)
            cal.to_record()  # range errors before the question
            question = f"store {args.import_file} as the calibration of the board on {device.url}?"
            if not args.yes and not confirmed(device, ask, question):
                raise PneumaError("not confirmed: the record is as it was (--yes skips the question)")
            record = _board.write_calibration(device, cal, unix_s=unix_s)
        print(channel_table(record))
        if args.export is not None:
            action = "export"
            try:
                args.export.write_text(json.dumps(record.to_dict(), indent=2) + "\n")
            except OSError as e:
                raise PneumaError(f"--export {args.export}: {e.strerror or e}") from e
            print(f"calibration: written to {args.export}", file=sys.stderr)
        report = BenchReport("calibration", record_checks(record), data={"action": action, **record.to_dict()})
        return report, None

    return measure


def register(checks: argparse._SubParsersAction) -> None:
    p = checks.add_parser(
        "calibration",
        help="show, reset, export or import the sensor calibration stored on the board",
        description=HELP,
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bench_arguments(p)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--show", action="store_true", help="print the record per channel")
    what.add_argument("--reset", action="store_true", help="erase the record (the host falls back to nominal)")
    what.add_argument("--export", type=Path, metavar="FILE", help="write the record as JSON to FILE")
    what.add_argument("--import", dest="import_file", type=Path, metavar="FILE", help="store FILE on the board")
    p.add_argument("--yes", action="store_true", help="do not ask before --reset or --import")
    p.set_defaults(func=lambda args: run_check(args, measure_with()))
