"""``host flash`` onto a real board: the header installed as the project's
``firmware/include/readout_weights.h`` (the previous one kept, and put back if the build fails),
then ``pio run -e ENV -t upload`` and the board's info frame checked.
"""

from __future__ import annotations

import shlex
import time
from pathlib import Path

from pneumarc import paths
from pneumarc.errors import PneumaError
from pneumarc.flash.build import Log, find_platformio, run_build, write_atomic
from pneumarc.flash.check import FlashResult, check_reported, wait_for_info
from pneumarc.flash.header import HEADER_IN_PROJECT, Header

DEFAULT_ENV = "megaatmega2560"
REBOOT_TIMEOUT_S = 15.0  # how long the board may take to answer after the upload


def _check_port(url: str) -> None:
    """Opens and closes the port, so that a missing or busy one is said before anything is built
    (pneumarc.device's messages)."""
    from pneumarc.device import _open

    _open(url).close()


def flash_board(
    header: Header,
    url: str,
    env: str = DEFAULT_ENV,
    project: Path = paths.REPO,
    log: Log = print,
    reboot_timeout_s: float = REBOOT_TIMEOUT_S,
) -> FlashResult:
    """Installs ``header`` in ``project``, builds and uploads ``env`` with PlatformIO to the board
    at ``url`` and checks its info frame.

    The previous header is kept in memory and in ``build/flash/previous_readout_weights.h``; if
    PlatformIO fails it is put back, and the error names the build's last error line (the whole
    output is in ``build/flash/pio.log``). The stock envs (``megaatmega2560``, ``uno``) need
    PlatformIO's registry once, as any PlatformIO user has; the ``offline_*`` twins of this
    repository build through ``tools/pio_offline.py`` but cannot upload (their platform has no
    uploader), so they are for checking that a header builds."""
    started = time.monotonic()
    if "://" in url:
        raise PneumaError(f"{url}: PlatformIO uploads to a serial device (e.g. /dev/ttyACM0), not to a URL")
    installed = project / HEADER_IN_PROJECT
    if not (project / "platformio.ini").is_file() or not installed.parent.is_dir():
        raise PneumaError(
            f"{project}: not a PneumaRC PlatformIO project (no platformio.ini or {HEADER_IN_PROJECT.parent})"
        )
    pio = find_platformio(env, project)
    _check_port(url)
    try:
        previous = installed.read_bytes()
    except FileNotFoundError:
        previous = None
    work = project / "build" / "flash"
    work.mkdir(parents=True, exist_ok=True)
    new = header.text.encode()
    target = f"{env} on {url}"
    log(f"flashing {target} with {header.describe()}")
    if previous != new:
        if previous is not None:
            write_atomic(work / "previous_readout_weights.h", previous)
        write_atomic(installed, new)
        log(
            f"installed it as {HEADER_IN_PROJECT} (the previous one is build/flash/previous_readout_weights.h; "
            "in a git checkout, `git checkout firmware/include/readout_weights.h` restores the default)"
        )
    argv = [*pio, "run", "-d", str(project), "-e", env, "-t", "upload", "--upload-port", url]
    log(f"building and uploading: {shlex.join(argv)}")
    try:
        run_build(argv, work / "pio.log", f"pio run -e {env} -t upload", cwd=project)
    except BaseException as e:
        if previous != new:
            if previous is None:
                installed.unlink(missing_ok=True)
            else:
                write_atomic(installed, previous)
        if isinstance(e, PneumaError):
            kept = "the previous header is back in place" if previous is not None else "no header left installed"
            raise PneumaError(f"{e}; {kept}") from None
        raise
    log("uploaded; waiting for the board to boot")
    info = wait_for_info(url, reboot_timeout_s)
    reported = int(info.fields["weights_hash"])
    check_reported(reported, header, f"the board on {url}")
    return FlashResult(url, target, header, None, reported, time.monotonic() - started, info)
