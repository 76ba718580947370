"""``host flash`` as a library: :func:`flash` reads the header, resolves the port and flashes the
board there, a real one (:mod:`~pneumarc.flash.board`) or a virtual rig's
(:mod:`~pneumarc.flash.virtual_rig`); a model over psi is quantised for that board's calibration
first (:mod:`~pneumarc.flash.calibrate`). See ``host flash --help`` and ``shared/readout_format.md``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from pneumarc import paths
from pneumarc.errors import PneumaError
from pneumarc.flash import calibrate
from pneumarc.flash.board import DEFAULT_ENV, flash_board
from pneumarc.flash.build import Log
from pneumarc.flash.check import FlashResult
from pneumarc.flash.header import Header, read_header
from pneumarc.flash.virtual_rig import find_rig, flash_virtual_rig
from pneumarc.ports import resolve_port
from pneumarc.record.readout_provenance import calibration_notes, header_calibration
from pneumarc.sim import rigs


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def flash(
    model: str | os.PathLike[str] | None = None,
    *,
    port: str | None = None,
    env: str | None = None,
    project: Path = paths.REPO,
    log: Log = print,
    calibration: str = "board",
    warn: Log = _stderr,
) -> FlashResult:
    """Flashes the header ``model`` names (:func:`read_header`) onto the board at ``port`` (a
    device, or a virtual rig's ``socket://`` URL; default ``$PNEUMARC_PORT`` or the one Arduino
    plugged in) and checks that it runs it. PneumaError, one line, for anything that fails; a
    failed build or upload leaves the previous header (or rig image) in place.

    A saved model over psi (``DIR`` or ``DIR/model.json``) is quantised for the board: with
    ``calibration="board"`` the board's calibration record is read first and the float model folded
    through it (the nominal calibration, with a WARNING line through ``warn``, when the record is not
    valid), and the header and ``flash.json`` are kept in ``DIR/flashed/0xHASH/``; with ``"nominal"``
    the board's record is not read (:func:`pneumarc.flash.calibrate.nominal_header`). A counts model
    is flashed as it is. A header whose banner names a board record other than the board's now is
    flashed with a WARNING line; so is a psi model when the board's record after flashing is not the
    one read before (an upload that erased the EEPROM), and ``flash.json`` says so."""
    if calibration not in calibrate.CALIBRATIONS:
        raise PneumaError(f"--calibration {calibration!r}: expected one of {', '.join(calibrate.CALIBRATIONS)}")
    psi = calibrate.psi_model(model)
    header: Header | None = None
    if psi is not None and calibration == "nominal":
        header = calibrate.nominal_header(psi)
        psi = None  # flashed as given: nothing of the board's is read or kept
    if header is None and psi is None:
        header = read_header(model, project)
    url = resolve_port(port)
    virtual = rigs.socket_port(url) is not None
    previous: int | None = None
    board_cal, board = None, {}
    if psi is not None:
        if virtual:
            find_rig(url, env)  # a wrong --env or a rig that is gone, before connecting
        board_cal, info = calibrate.read_board_calibration(url, psi.shown, log, warn)
        previous = int(info.fields["weights_hash"])
        header = calibrate.header_for(psi, board_cal)
        board = info.calibration_board()
    assert header is not None
    if virtual:
        result = flash_virtual_rig(header, url, env, log, previous_hash=previous)
    else:
        result = flash_board(header, url, env or DEFAULT_ENV, project, log)
    if psi is not None and board_cal is not None:
        changed = calibrate.record_changed(psi, result, board)
        if changed is not None:
            warn(changed)
        try:
            kept = calibrate.keep_flashed(psi, result, board_cal, board, changed)
            log(f"kept the flashed header and its calibration in {kept}")
        except OSError as e:
            warn(f"WARNING: flashed, but cannot keep the header in {psi.path.parent}: {e.strerror}")
    elif result.info is not None:
        for line in calibration_notes(header_calibration(header.text), result.info.fields):
            (warn if line.startswith("WARNING") else log)(line)
    return result
