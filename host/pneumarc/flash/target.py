"""``host flash`` as a library: :func:`flash` reads the header, resolves the port and flashes the
board there, a real one (:mod:`~pneumarc.flash.board`) or a virtual rig's
(:mod:`~pneumarc.flash.virtual_rig`). See ``host flash --help`` and ``shared/readout_format.md``.
"""

from __future__ import annotations

import os
from pathlib import Path

from pneumarc import paths
from pneumarc.flash.board import DEFAULT_ENV, flash_board
from pneumarc.flash.build import Log
from pneumarc.flash.check import FlashResult
from pneumarc.flash.header import read_header
from pneumarc.flash.virtual_rig import flash_virtual_rig
from pneumarc.ports import resolve_port
from pneumarc.sim import rigs


def flash(
    model: str | os.PathLike[str] | None = None,
    *,
    port: str | None = None,
    env: str | None = None,
    project: Path = paths.REPO,
    log: Log = print,
) -> FlashResult:
    """Flashes the header ``model`` names (:func:`read_header`) onto the board at ``port`` (a
    device, or a virtual rig's ``socket://`` URL; default ``$PNEUMARC_PORT`` or the one Arduino
    plugged in) and checks that it runs it. PneumaError, one line, for anything that fails; a
    failed build or upload leaves the previous header (or rig image) in place."""
    header = read_header(model, project)
    url = resolve_port(port)
    if rigs.socket_port(url) is not None:
        return flash_virtual_rig(header, url, env, log)
    return flash_board(header, url, env or DEFAULT_ENV, project, log)
