"""The sensor calibration record in the board's EEPROM (``shared/eeprom_layout.md``): read it into a
:class:`pneumarc.calibration.Calibration` (:func:`read_record`, :func:`board_calibration`), write one
(:func:`write_calibration`), blank it (:func:`erase_calibration`). The commands: ``shared/wire_format.md``.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pneumarc import wire
from pneumarc.calibration import CHANNEL_NAMES, CHANNELS, Calibration
from pneumarc.device import Device, DeviceInfo, utc_text
from pneumarc.errors import PneumaError

BUSY_RETRY_S = 3.0
"""How long a command refused with ``storage_busy`` is sent again: a whole record (78 bytes at
3.4 ms on the ATmega) is written in 0.27 s; ten times that leaves room for a slow link."""
SETTLE_S = 3.0
"""How long, after commit or erase, the info frame may take to show the new record."""
ERASED_U32 = 0xFFFFFFFF
"""A u32 of erased EEPROM (0xFF bytes): a serial that was never written."""
MAGIC = b"PC"
LAYOUT_VERSION = 1


def record_bytes(serial: int, unix_s: int, channels: Sequence[tuple[int, int]]) -> bytes:
    """Bytes 0..75 of the record as ``shared/eeprom_layout.md`` lays them out (little-endian):
    magic, layout version, channel count, serial, date, then ``(offset_mcounts, gain_npsi_per_count)``
    per channel."""
    head = MAGIC + bytes([LAYOUT_VERSION, len(channels)]) + struct.pack("<II", serial, unix_s)
    return head + b"".join(struct.pack("<iI", offset, gain) for offset, gain in channels)


def record_crc(serial: int, unix_s: int, channels: Sequence[tuple[int, int]]) -> int:
    """The record's CRC (bytes 76..77): CRC-16/CCITT-FALSE, the wire's, over :func:`record_bytes`."""
    return wire.crc16(record_bytes(serial, unix_s, channels))


@dataclass(frozen=True)
class BoardChannel:
    """One channel as stored: ``psi = gain * (counts - offset)``, offset in 1/1000 count, gain in
    1e-9 psi per count; gain 0: not fitted."""

    channel: int
    offset_mcounts: int
    gain_npsi_per_count: int

    @property
    def name(self) -> str:
        return CHANNEL_NAMES[self.channel]

    @property
    def fitted(self) -> bool:
        return self.gain_npsi_per_count != 0


@dataclass(frozen=True)
class BoardRecord:
    """The record as the board reports it: the status, serial, date and CRC of its info frame
    (serial, date and CRC are 0 unless valid), and the channels and serial as stored (``calibration`` frames)."""

    status: str
    serial: int
    unix_s: int
    crc: int
    channels: tuple[BoardChannel, ...]
    stored_serial: int
    pga: int = 0

    @property
    def valid(self) -> bool:
        return self.status == "valid"

    def source(self) -> str:
        """Where the psi numbers come from: the record (serial, date, CRC), or nominal and why."""
        if not self.valid:
            return f"nominal: board record {self.status}"
        text = f"board record serial {self.serial}, fitted {utc_text(self.unix_s)}, crc 0x{self.crc:04X}"
        unfitted = [c.name for c in self.channels if not c.fitted]
        return text + (f"; nominal for {', '.join(unfitted)} (not fitted)" if unfitted else "")

    def calibration(self) -> Calibration:
        """The numbers that turn this board's counts into psi: the record's when it is valid
        (nominal for a channel it does not fit), else the nominal ones for every channel."""
        stored = [(c.offset_mcounts, c.gain_npsi_per_count) for c in self.channels]
        return Calibration.from_record(stored if self.valid else [(0, 0)] * CHANNELS, self.source(), self.pga)

    def board(self) -> dict[str, Any]:
        """Status, serial, date and CRC (a trial's ``calibration_board``, the export's ``board``)."""
        return {
            "status": self.status,
            "serial": self.serial,
            "unix_s": self.unix_s,
            "date_utc": utc_text(self.unix_s) if self.valid else None,
            "crc": f"0x{self.crc:04X}",
        }

    def to_dict(self) -> dict[str, Any]:
        """:meth:`Calibration.to_dict` of :meth:`calibration`, with the board's status and the stored channels."""
        return {
            **self.calibration().to_dict(),
            "board": self.board(),
            "stored": {
                "serial": self.stored_serial,
                "channels": [
                    {
                        "channel": c.name,
                        "offset_mcounts": c.offset_mcounts,
                        "gain_npsi_per_count": c.gain_npsi_per_count,
                    }
                    for c in self.channels
                ],
            },
        }

    def next_serial(self) -> int:
        """The serial of the next fit on this board: the stored one plus 1 (counting on across an
        erase, which blanks only the magic), 1 on a board that never had one."""
        previous = max(self.serial, 0 if self.stored_serial == ERASED_U32 else self.stored_serial)
        if previous >= ERASED_U32 - 1:
            raise PneumaError(f"the board's calibration serial {previous} cannot count up: erase its EEPROM first")
        return previous + 1


def refresh_info(device: Device) -> DeviceInfo:
    """The board's info frame, asked for again (its calibration fields follow the record)."""
    device.request("get_info", "info")
    return device.info


def read_record(device: Device, *, fresh: bool = True) -> BoardRecord:
    """Every channel of the board's record (get_calibration 0..7, asked again while a write
    still runs: storage_busy), with the info frame's status, serial, date and CRC (asked for
    again unless ``fresh`` is False)."""
    info = refresh_info(device) if fresh else device.info
    channels = []
    stored_serial = 0
    for ch in range(CHANNELS):
        f = device.request("get_calibration", "calibration", busy_retry_s=BUSY_RETRY_S, channel=ch).fields
        if f["channel"] != ch:
            raise PneumaError(f"get_calibration {ch} was answered with channel {f['channel']}")
        channels.append(BoardChannel(ch, _int(f, "offset_mcounts"), _int(f, "gain_npsi_per_count")))
        stored_serial = _int(f, "serial")
    fi = info.fields
    return BoardRecord(
        status=info.calibration_status,
        serial=_int(fi, "calibration_serial"),
        unix_s=_int(fi, "calibration_unix_s"),
        crc=_int(fi, "calibration_crc"),
        channels=tuple(channels),
        stored_serial=stored_serial,
        pga=_int(fi, "adc_pga"),
    )


def board_calibration(device: Device) -> tuple[Calibration, BoardRecord | None]:
    """The calibration that turns this board's counts into psi, from its info frame as connected:
    the record's channels when it is valid; nominal (and None for the record) when it is not,
    without asking for the channels."""
    info = device.info
    if not info.calibration_valid:
        pga = _int(info.fields, "adc_pga")
        return Calibration.from_record(
            [(0, 0)] * CHANNELS, f"nominal: board record {info.calibration_status}", pga
        ), None
    record = read_record(device, fresh=False)
    return record.calibration(), record


def write_calibration(
    device: Device, calibration: Calibration, *, serial: int | None = None, unix_s: int | None = None
) -> BoardRecord:
    """Stores ``calibration`` as the board's record: set_calibration per channel (a channel that
    is not fitted as gain 0), then commit_calibration with ``serial`` (default: the previous one
    plus 1) and ``unix_s`` (default: now); waits for the info frame to show it valid with that
    serial, and returns it read back once its channels, date and CRC (computed here of what was
    sent) are the ones sent. Range errors, and a serial the board's valid record has already
    (its info frame would pass the check before the new bytes land), come before anything is written."""
    channels = calibration.to_record()
    if not any(gain for _, gain in channels):
        raise PneumaError("nothing to store: every channel of this calibration is nominal (none is fitted)")
    previous = read_record(device)
    serial = previous.next_serial() if serial is None else serial
    unix_s = int(time.time()) if unix_s is None else unix_s
    for name, value in (("serial", serial), ("date", unix_s)):
        if not 0 <= value <= ERASED_U32:
            raise PneumaError(f"calibration {name} {value}: the record stores a u32 (0..{ERASED_U32})")
    if previous.valid and serial == previous.serial:
        raise PneumaError(
            f"calibration serial {serial} is the serial of the board's record now: the new record could not be "
            "told from it once written (give another serial, or none to count up)"
        )
    for ch, (offset_mcounts, gain_npsi) in enumerate(channels):
        device.request(
            "set_calibration",
            "ack",
            busy_retry_s=BUSY_RETRY_S,
            channel=ch,
            offset_mcounts=offset_mcounts,
            gain_npsi_per_count=gain_npsi,
        )
    device.request("commit_calibration", "ack", busy_retry_s=BUSY_RETRY_S, serial=serial, unix_s=unix_s)
    info = _settle(device, lambda i: i.calibration_valid and i.fields["calibration_serial"] == serial, "valid")
    record = read_record(device, fresh=False)
    stored = [(c.offset_mcounts, c.gain_npsi_per_count) for c in record.channels]
    if stored != channels:
        bad = [CHANNEL_NAMES[i] for i, (a, b) in enumerate(zip(stored, channels, strict=True)) if a != b]
        raise PneumaError(
            f"the board's record reads back different for {', '.join(bad)} (status {info.calibration_status})"
        )
    if record.unix_s != unix_s:
        raise PneumaError(f"the board's record serial {serial} reads back dated {record.unix_s}, not the {unix_s} sent")
    crc = record_crc(serial, unix_s, channels)
    if record.crc != crc:
        raise PneumaError(
            f"the board's record serial {serial} has CRC 0x{record.crc:04X}, not the 0x{crc:04X} of what was sent "
            "(shared/eeprom_layout.md): it does not hold the record written"
        )
    return record


def erase_calibration(device: Device) -> BoardRecord:
    """Blanks the board's record (erase_calibration: status missing, the host falls back to nominal)."""
    device.request("erase_calibration", "ack", busy_retry_s=BUSY_RETRY_S)
    _settle(device, lambda i: i.calibration_status == "missing", "missing")
    return read_record(device, fresh=False)


def _settle(device: Device, done: Callable[[DeviceInfo], bool], want: str) -> DeviceInfo:
    """Asks for the info frame until ``done(info)`` (the EEPROM's bytes are written over several ticks)."""
    deadline = time.monotonic() + SETTLE_S
    while True:
        info = refresh_info(device)
        if done(info):
            return info
        if time.monotonic() >= deadline:
            raise PneumaError(
                f"the board's calibration record reads {info.calibration_status}, not {want}, "
                f"{SETTLE_S:g} s after the command"
            )
        time.sleep(0.02)


def _int(fields: Mapping[str, Any], name: str) -> int:
    v = fields[name]
    if isinstance(v, tuple):
        raise PneumaError(f"the frame's field {name!r} is an array, not a number (shared/wire_format.json)")
    return int(v)
