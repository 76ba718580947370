"""Finding the rig's serial port: ``host ports`` and the ``--port`` default of ``host`` commands.

``--port`` takes a device path (``/dev/ttyACM0``, ``COM3``) or a pyserial URL (the virtual rig's
``socket://127.0.0.1:PORT``); without it, ``$PNEUMARC_PORT``, else the one likely Arduino
(:func:`resolve_port`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from pneumarc.errors import PneumaError

PORT_ENV = "PNEUMARC_PORT"

# USB VID:PID of the boards and USB-serial bridges an Arduino Uno or Mega shows up as.
KNOWN_BOARDS: dict[tuple[int, int], str] = {
    (0x2341, 0x0043): "Arduino Uno R3",
    (0x2341, 0x0001): "Arduino Uno",
    (0x2341, 0x0010): "Arduino Mega 2560",
    (0x2341, 0x0042): "Arduino Mega 2560 R3",
    (0x2341, 0x0243): "Arduino Uno (genuine, later)",
    (0x2A03, 0x0043): "Arduino Uno R3 (arduino.org)",
    (0x2A03, 0x0042): "Arduino Mega 2560 R3 (arduino.org)",
    (0x1A86, 0x7523): "CH340 (Arduino clone)",
    (0x0403, 0x6001): "FTDI FT232R (Arduino clone)",
    (0x10C4, 0xEA60): "CP210x (Arduino clone)",
}
ARDUINO_VID = 0x2341


@dataclass(frozen=True)
class PortInfo:
    device: str
    description: str
    vid: int | None
    pid: int | None
    serial_number: str | None

    @property
    def board(self) -> str | None:
        """What the VID:PID says the port is, when it is an Arduino or a clone's bridge."""
        if self.vid is None or self.pid is None:
            return None
        name = KNOWN_BOARDS.get((self.vid, self.pid))
        if name is None and self.vid in (ARDUINO_VID, 0x2A03):
            name = "Arduino (unknown model)"
        return name

    def line(self) -> str:
        ids = f"{self.vid:04X}:{self.pid:04X}" if self.vid is not None and self.pid is not None else "no USB id"
        mark = f"  <- likely {self.board}" if self.board else ""
        return f"{self.device:20s} {ids:10s} {self.description}{mark}"


def list_ports() -> list[PortInfo]:
    """The serial ports of this machine, likely Arduinos first."""
    from serial.tools import list_ports as lp

    ports = [PortInfo(p.device, p.description or "", p.vid, p.pid, p.serial_number) for p in lp.comports()]
    return sorted(ports, key=lambda p: (p.board is None, p.device))


def resolve_port(
    port: str | None, ports: Sequence[PortInfo] | None = None, env: Mapping[str, str] | None = None
) -> str:
    """``port`` if given, else ``$PNEUMARC_PORT``, else the one port whose USB VID:PID is a known
    Arduino or Arduino-clone bridge. Several candidates, or none, is an error that says what was found."""
    if port:
        return port
    env = os.environ if env is None else env
    if env.get(PORT_ENV):
        return env[PORT_ENV]
    ports = list_ports() if ports is None else ports
    likely = [p for p in ports if p.board]
    if len(likely) == 1:
        return likely[0].device
    if not likely:
        return _none_found(ports)
    names = ", ".join(f"{p.device} ({p.board})" for p in likely)
    raise PneumaError(f"{len(likely)} Arduinos found ({names}): choose one with --port or ${PORT_ENV}")


def _none_found(ports: Sequence[PortInfo]) -> str:
    seen = ", ".join(p.device for p in ports) or "none"
    raise PneumaError(
        f"no Arduino found (serial ports: {seen}): plug the rig in, or give --port "
        f"(or ${PORT_ENV}); `host sim` prints a virtual rig's port"
    )
