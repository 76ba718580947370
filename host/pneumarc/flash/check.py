"""The board after flashing: its info frame must report the header's weights hash, which the
firmware computes of the model it runs; :class:`FlashResult` says what a flash did.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pneumarc.device import DeviceInfo, connect
from pneumarc.errors import PneumaError
from pneumarc.flash.header import Header


@dataclass(frozen=True)
class FlashResult:
    """What :func:`flash` did."""

    url: str
    target: str  # "megaatmega2560 on /dev/ttyACM0", "virtual rig (native board)"
    header: Header
    previous_hash: int | None  # the board's weights hash before, when it was read
    reported_hash: int  # what the board's info frame says now (== header.hash)
    seconds: float
    info: DeviceInfo | None = None  # the board's info frame after flashing


def read_info(url: str, timeout_s: float) -> DeviceInfo:
    """Connects (which resets the board) and returns its info frame."""
    with connect(url, info_timeout_s=timeout_s) as device:
        return device.info


def read_info_hash(url: str, timeout_s: float) -> tuple[int, str]:
    """Connects (which resets the board) and returns the info frame's weights hash and board name."""
    info = read_info(url, timeout_s)
    return int(info.fields["weights_hash"]), info.board


def wait_for_board(url: str, timeout_s: float) -> int:
    """The weights hash the board reports once it answers again after the upload."""
    return int(wait_for_info(url, timeout_s).fields["weights_hash"])


def wait_for_info(url: str, timeout_s: float) -> DeviceInfo:
    """The board's info frame once it answers again after the upload."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return read_info(url, min(3.0, timeout_s))
        except PneumaError as e:
            if time.monotonic() >= deadline:
                raise PneumaError(f"flashed, but the board did not answer afterwards: {e}") from None
            time.sleep(0.5)


def check_reported(reported: int, header: Header, where: str) -> None:
    """PneumaError unless the board reports the header's ``kReadoutWeightsHash``: the firmware
    computes that hash of the model it actually runs (``verifyDefaultReadoutModel``), so a match
    shows the new weights are live."""
    if reported != header.hash:
        raise PneumaError(
            f"{where} reports weights hash 0x{reported:08X} after flashing, the header "
            f"0x{header.hash:08X}: the new weights are not running"
        )
