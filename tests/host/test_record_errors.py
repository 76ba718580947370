"""Bad input to ``host info`` / ``host record``: one line on stderr, a non-zero exit, nothing lost.

The ports used here are real: pyserial's ``loop://`` (a port where nothing answers), a pseudo
terminal (a device path another program holds), and TCP servers that send what a wrong device
would: noise, or an info frame of another protocol version built by the reference encoder of
tools/make_golden.py (not by pneumarc).
"""

from __future__ import annotations

import os
import socket
import threading
import time

import pytest

from flash_helpers import INFO, WIRE_PROTOCOL
from pneumarc.cli import main


def one_line_error(capsys, argv: list[str], command: str) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith(f"host {command}: error: ") and err.count("\n") == 1, err
    return err


class ByteServer:
    """A TCP server that sends ``payload`` to whoever connects, then stays open."""

    def __init__(self, payload: bytes) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.payload = payload
        self.url = f"socket://127.0.0.1:{self.sock.getsockname()[1]}"
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        try:
            conn, _ = self.sock.accept()
        except OSError:
            return
        with conn:
            time.sleep(0.2)  # pyserial's open() discards what arrived before it returned
            conn.sendall(self.payload)
            try:
                while conn.recv(100):
                    pass
            except OSError:
                pass

    def close(self) -> None:
        self.sock.close()


def test_nothing_answering(capsys) -> None:
    err = one_line_error(capsys, ["info", "--port", "loop://"], "info")
    assert "no frame in 3 s at 115200 baud on loop://: is PneumaRC firmware flashed?" in err


def test_noise_is_not_firmware(capsys) -> None:
    server = ByteServer(os.urandom(3000).replace(b"\x00", b"\x01") + b"\x00" + os.urandom(500))
    try:
        err = one_line_error(capsys, ["info", "--port", server.url], "info")
    finally:
        server.close()
    assert "but no info frame" in err and "not PneumaRC firmware" in err


def test_protocol_version_mismatch(capsys, ref_wire) -> None:
    info = {**INFO, "firmware_version": (9, 0, 0), "protocol_version": WIRE_PROTOCOL + 1, "weights_hash": 1}
    server = ByteServer(b"\x00" + ref_wire("info", 0, 5, info))
    try:
        err = one_line_error(capsys, ["info", "--port", server.url], "info")
    finally:
        server.close()
    assert f"protocol version {WIRE_PROTOCOL + 1}, this host speaks {WIRE_PROTOCOL}" in err


def test_unknown_port(capsys) -> None:
    err = one_line_error(capsys, ["info", "--port", "/dev/ttyPNEUMARC-NOPE"], "info")
    assert "/dev/ttyPNEUMARC-NOPE" in err and "host ports" in err


def test_busy_port(capsys) -> None:
    import serial

    master, slave = os.openpty()
    path = os.ttyname(slave)
    holder = serial.Serial(path, exclusive=True)  # another program has the port
    try:
        err = one_line_error(capsys, ["info", "--port", path], "info")
    finally:
        holder.close()
        os.close(master)
        os.close(slave)
    assert path in err and "has the port open" in err


def test_existing_output_is_refused_before_connecting(capsys, tmp_path) -> None:
    (tmp_path / "t.csv").write_text("keep me\n")
    err = one_line_error(
        capsys, ["record", "--port", "loop://", "--out", str(tmp_path / "t"), "--no-progress"], "record"
    )
    assert "exists" in err and "--overwrite" in err
    assert (tmp_path / "t.csv").read_text() == "keep me\n"


@pytest.mark.parametrize(
    ("argv", "choices"),
    [
        (["record", "--waveform", "sine", "--out", "x"], "choose from axial, circular, triangular"),
        (["record", "--topology", "open", "--out", "x"], "choose from sealed, coupled"),
        (["record", "--duration", "-3", "--out", "x"], "expected a number above 0"),
    ],
)
def test_bad_arguments_name_the_valid_choices(capsys, argv: list[str], choices: str) -> None:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert choices in capsys.readouterr().err.replace("'", "")


def test_no_arduino_found_says_what_to_do(capsys, monkeypatch) -> None:
    from pneumarc import ports

    monkeypatch.delenv(ports.PORT_ENV, raising=False)
    monkeypatch.setattr(ports, "list_ports", lambda: [ports.PortInfo("/dev/ttyS0", "n/a", None, None, None)])
    err = one_line_error(capsys, ["info"], "info")
    assert "no Arduino found (serial ports: /dev/ttyS0)" in err and "--port" in err


def test_port_resolution() -> None:
    from pneumarc.ports import PortInfo, resolve_port

    uno = PortInfo("/dev/ttyACM0", "Arduino Uno", 0x2341, 0x0043, "123")
    ftdi = PortInfo("/dev/ttyUSB0", "FT232R", 0x0403, 0x6001, None)
    other = PortInfo("/dev/ttyS0", "n/a", None, None, None)
    assert resolve_port("COM7", [uno], {}) == "COM7"
    assert resolve_port(None, [uno], {"PNEUMARC_PORT": "/dev/ttyX"}) == "/dev/ttyX"
    assert resolve_port(None, [other, uno], {}) == "/dev/ttyACM0"
    from pneumarc.errors import PneumaError

    with pytest.raises(PneumaError, match="2 Arduinos found"):
        resolve_port(None, [uno, ftdi], {})
    assert uno.board == "Arduino Uno R3" and other.board is None


def test_durations_go_to_the_firmware_in_whole_ticks() -> None:
    """The firmware takes a duration only when it is a whole number of ticks (10 ms at 100 Hz)."""
    from pneumarc.record.session import whole_ticks_ms

    assert [whole_ticks_ms(s, 100) for s in (200, 3.344, 3.346, 0.001)] == [200_000, 3340, 3350, 10]
    assert whole_ticks_ms(1.0, 128) == 1000 and whole_ticks_ms(0.01, 128) % 125 == 0  # 128 Hz: 125 ms = 16 ticks
