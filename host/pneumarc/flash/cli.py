"""``host flash``: its parser, a thin wrapper over :func:`pneumarc.flash.target.flash`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pneumarc import paths
from pneumarc.flash import target as _flash
from pneumarc.flash.board import DEFAULT_ENV
from pneumarc.flash.build import PIO_ENV_VAR
from pneumarc.flash.calibrate import CALIBRATIONS
from pneumarc.ports import PORT_ENV

EPILOG = f"""\
examples:
  host flash --model models/m1                        # the one Arduino plugged in, env {DEFAULT_ENV}
  host flash --env uno --port /dev/ttyUSB0 --model models/m1/readout_weights.h
  host flash --port socket://127.0.0.1:40547 --model models/m1   # the virtual rig `host sim` serves there
  host flash                                          # re-flash firmware/include/readout_weights.h as it is

a real board: the header is installed as firmware/include/readout_weights.h, then
`pio run -e ENV -t upload --upload-port PORT` builds and uploads; if that fails, the previous
header is put back and the build's last error line is shown (the whole log: build/flash/pio.log).
PlatformIO is `pio` or `platformio` on PATH, else `python -m platformio`; ${PIO_ENV_VAR} overrides
it. The offline_* envs build through tools/pio_offline.py but have no uploader.

a virtual rig: its board's image is rebuilt against the header in build/flash/ (firmware/include
is not touched) and replaces the one the rig runs; the board restarts from it at the reset this
command's connection causes. A build that did not compile the new header is a build error and
installs nothing; if the board then reports another hash, the previous image is put back and
the board restarted from it.

Either way the board's info frame must then report the header's weights hash.

a model over psi (a `host train --out` folder or model.json whose input is psi): the firmware
reads ADC counts, so the model is quantised for the board it goes to. host flash connects to the
board first, reads its calibration record (host bench calibration --show) and folds the float
model through it (counts = offset + psi / gain per pouch, shared/calibration.md section 2), with
the overflow proof checked before anything is built; a board whose record is missing or corrupt
gets the nominal calibration, with a WARNING line. The header's banner names the record (serial,
CRC) or the nominal fallback, and the header and a flash.json are kept in DIR/flashed/0xHASH/
(PNEUMARC_HEADERS=DIR/flashed lets host info find them). host info warns when the board's record
has changed since, and host flash of such a header (a .h file) says so: flash the model
folder again. --calibration nominal does not read the board: the
model's own header when host train quantised it through the nominal calibration, else the model
quantised through it now (as host export --calibration nominal).
A model over counts is flashed as it is: the board's calibration does not change what it computes.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "flash",
        help="install a readout header, build and upload the firmware, check the board runs it",
        description="Flash a readout weights header: onto a real board with PlatformIO, or into a virtual rig's "
        "simulated board; then check that the board's info frame reports the header's weights hash.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--model",
        type=Path,
        metavar="PATH",
        help="a `host train --out` folder, its model.json, or a readout_weights.h (default: the project's "
        "firmware/include/readout_weights.h)",
    )
    p.add_argument(
        "--port",
        help=f"serial port, or a virtual rig's socket:// URL (default: ${PORT_ENV}, else the one Arduino plugged in)",
    )
    p.add_argument(
        "--env",
        metavar="ENV",
        help=f"PlatformIO env of a real board (default: {DEFAULT_ENV}; a virtual rig's board is built for its backend)",
    )
    p.add_argument(
        "--project",
        type=Path,
        default=paths.REPO,
        metavar="DIR",
        help="the PlatformIO project to build (default: this checkout)",
    )
    p.add_argument(
        "--calibration",
        choices=CALIBRATIONS,
        default="board",
        help="for a model over psi: quantise it through the board's calibration record (default; nominal when "
        "the board has none, with a warning) or through the nominal one without reading the board; a counts "
        "model ignores it",
    )
    p.set_defaults(func=cmd_flash)


def cmd_flash(args: argparse.Namespace) -> int:
    result = _flash.flash(
        args.model,
        port=args.port,
        env=args.env,
        project=args.project,
        log=lambda line: print(line, flush=True),
        calibration=args.calibration,
    )
    was = f" (was 0x{result.previous_hash:08X})" if result.previous_hash is not None else ""
    print(
        f"flashed {result.target}: the board reports weights hash 0x{result.reported_hash:08X}{was}, the "
        f"header's, in {result.seconds:.1f} s"
    )
    sys.stdout.flush()
    return 0
