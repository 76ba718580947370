"""A model over psi quantised for the board it is flashed to: the board's calibration record read
first (``shared/eeprom_layout.md``), the float model folded through it (``shared/readout_format.md``
§4, ``nearest``), the overflow proof checked, and what was flashed kept in ``DIR/flashed/``.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pneumarc.calibration import Calibration
from pneumarc.device import DeviceInfo, connect
from pneumarc.errors import PneumaError
from pneumarc.flash.build import write_atomic
from pneumarc.flash.check import FlashResult
from pneumarc.flash.header import HEADER_NAME, Header
from pneumarc.train.header import generate_header, parse_header
from pneumarc.train.pipeline import TrainedReadout, load, with_calibration

CALIBRATIONS = ("board", "nominal")
"""``host flash --calibration``: a psi model through the board's record (default) or the nominal one."""
FLASHED_DIR = "flashed"
"""``DIR/flashed/0xHASH/``: each header ``host flash`` quantised for a board from ``DIR/model.json``."""
BOARD_INFO_TIMEOUT_S = 5.0

Warn = Callable[[str], None]


@dataclass(frozen=True)
class PsiModel:
    """A saved ``host train --out`` model over psi: its readout, its ``model.json``, and how it was named."""

    readout: TrainedReadout
    path: Path
    shown: str


def psi_model(model: str | os.PathLike[str] | None) -> PsiModel | None:
    """The saved model ``model`` names (a ``host train --out`` folder with a ``model.json``, or a
    ``model.json``) when it reads pressures (psi); None for a header, a counts model, or nothing."""
    if model is None:
        return None
    path = Path(model)
    if path.is_dir():
        path = path / "model.json"
    if path.suffix != ".json" or not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None  # read_header says what is wrong with it
    if not isinstance(doc, dict) or doc.get("input") != "psi":
        return None
    return PsiModel(load(path), path, os.fspath(model))


def header_for(psi: PsiModel, calibration: Calibration, nominal: bool = False) -> Header:
    """The header of ``psi`` quantised through ``calibration`` (μ_counts = offset + μ_psi / gain,
    σ_counts = σ_psi / gain), its banner naming the calibration and the command that makes it
    (``host flash --model``, or ``host export``'s with ``nominal``); a one-line PneumaError when it
    cannot be put in the firmware's format or its overflow proof does not hold."""
    what = f"{psi.shown}: cannot quantise it through {calibration.source}"
    try:
        if nominal:
            readout = with_calibration(psi.readout, "nominal")
        else:
            readout = with_calibration(psi.readout, calibration, command=f"host flash --model {psi.shown}")
    except PneumaError as e:
        raise PneumaError(f"{what}: {e}") from None
    q = readout.quantised
    assert q is not None
    if not q.proof.holds:
        raise PneumaError(f"{what}: the overflow proof fails ({'; '.join(q.proof.lines()[:2])})")
    text = generate_header(readout)
    return Header(text, f"{psi.shown} (psi, quantised through {calibration.source})", parse_header(text, psi.shown))


def nominal_header(psi: PsiModel) -> Header | None:
    """``--calibration nominal``: None when ``host train`` quantised the model through the nominal
    calibration already (its own header is flashed, as without a board), else the model quantised
    through the nominal calibration now (as ``host export --calibration nominal``)."""
    r, nominal = psi.readout, Calibration.nominal(0)
    if r.quantised is not None and r.calibration is not None:
        numbers = (r.calibration.sensor_offset_counts, r.calibration.sensor_gain_psi_per_count)
        if numbers == (nominal.sensor_offset_counts, nominal.sensor_gain_psi_per_count):
            return None
    return header_for(psi, nominal, nominal=True)


def read_board_calibration(
    url: str, what: str, log: Callable[[str], None], warn: Warn
) -> tuple[Calibration, DeviceInfo]:
    """The calibration the board at ``url`` turns counts into psi with (its record's channels when it
    is valid, else nominal with a WARNING line), and its info frame. Connecting resets the board."""
    try:
        with connect(url, info_timeout_s=BOARD_INFO_TIMEOUT_S) as device:
            from pneumarc.bench.board_calibration import board_calibration

            calibration, _record = board_calibration(device)
            info = device.info
    except PneumaError as e:
        raise PneumaError(
            f"cannot read the board's calibration record to quantise {what} for it: {e} (--calibration "
            "nominal flashes it without)"
        ) from None
    if info.calibration_valid:
        log(f"the board's calibration: {calibration.source}")
    else:
        warn(
            f"WARNING: the board's calibration record is {info.calibration_status}: {what} is quantised "
            "through the NOMINAL calibration (shared/calibration.md section 2); fit one with host bench "
            "zero/gain and flash again"
        )
    return calibration, info


def _record_text(board: dict[str, Any]) -> str:
    if board.get("status") == "valid":
        return f"board record serial {board.get('serial')}, crc {board.get('crc')}"
    return f"board record {board.get('status')}"


def flashed_folder(psi: PsiModel, result: FlashResult) -> Path:
    """``DIR/flashed/0xHASH/``: where :func:`keep_flashed` keeps what was flashed."""
    return psi.path.parent / FLASHED_DIR / f"0x{result.reported_hash:08X}"


def record_changed(psi: PsiModel, result: FlashResult, before: dict[str, Any]) -> str | None:
    """A WARNING line when the board's calibration record after flashing (``result.info``'s
    :meth:`~pneumarc.device.DeviceInfo.calibration_board`) is not the one ``psi`` was quantised
    through (``before``): an upload that erased the EEPROM (an ISP programmer's chip erase) leaves a
    header folded through a record the board no longer has. None when they are the same, or when the
    board's info after flashing is not known."""
    if result.info is None:
        return None
    after = result.info.calibration_board()
    if after == before:
        return None
    kept = flashed_folder(psi, result) / "flash.json"
    again = "flash again"
    if before.get("status") == "valid":
        again = f"store it again (host bench calibration --import {kept}) and flash again"
    return (
        f"WARNING: the board's calibration record changed while flashing: {_record_text(before)} before, "
        f"{_record_text(after)} now (did the upload erase the EEPROM?); {psi.shown} was quantised through the "
        f"one before, so its psi are not this board's now: {again}"
    )


def keep_flashed(
    psi: PsiModel,
    result: FlashResult,
    calibration: Calibration,
    board: dict[str, Any],
    warning: str | None = None,
) -> Path:
    """Writes the flashed header and what it was quantised through into ``DIR/flashed/0xHASH/``
    (``readout_weights.h``, ``flash.json``: the record before flashing as ``calibration_board``, the
    one the board reports after as ``calibration_board_after``, and :func:`record_changed`'s
    ``warning``, None when they are the same); returns that folder. ``$PNEUMARC_HEADERS=DIR/flashed`` lets
    ``host info`` find them."""
    folder = flashed_folder(psi, result)
    record = {
        "weights_hash": f"0x{result.reported_hash:08X}",
        "model": str(psi.path),
        "target": result.target,
        "port": result.url,
        "flashed_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "calibration": calibration.to_dict(),
        "calibration_board": board,
        "calibration_board_after": None if result.info is None else result.info.calibration_board(),
        "warning": warning,
    }
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / HEADER_NAME, result.header.text.encode())
    write_atomic(folder / "flash.json", (json.dumps(record, indent=1) + "\n").encode())
    return folder
