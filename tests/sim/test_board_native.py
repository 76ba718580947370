"""Drives build/sim/board_native through the board-process protocol (sim/PROTOCOL.md).

Standard library only: the frame layouts come from shared/wire_format.json, the COBS and
CRC-16/CCITT-FALSE are written out here from shared/wire_format.md, and the start_waveform
command is the golden frame of shared/golden/frames.tsv. Run with
    python3 -m pytest -q tests/sim/test_board_native.py
(the fixture builds the board with `make -C sim native` first).
"""

from __future__ import annotations

import json
import struct
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BOARD = REPO / "build" / "sim" / "board_native"
WIRE = json.loads((REPO / "shared" / "wire_format.json").read_text())
FRAMES = {f["name"]: f for f in WIRE["frames"]}
TYPE_NAMES = {f["id"]: f["name"] for f in WIRE["frames"]}
FAULT_BIT = WIRE["flags"]["faults"]
STATUS_BIT = WIRE["flags"]["status"]
EVENT = WIRE["enums"]["event_code"]
_STRUCT_CODES = {"u8": "B", "u16": "H", "i16": "h", "u32": "I", "i32": "i"}

STEP_US = 10_000
ONE_VOLT_UV = 1_000_000
# ADS1115 at +-6.144 V (the firmware's default PGA): LSB = 6.144 V / 32768 = 187.5 uV (SBAS444D
# §9.3.3), so 1.0 V reads round(5333.33) = 5333.
COUNTS_AT_1V = 5333
UNWRITTEN = 0xFFFF


def golden_frame(name: str) -> bytes:
    for line in (REPO / "shared" / "golden" / "frames.tsv").read_text().splitlines():
        cols = line.split("\t")
        if cols[0] == name:
            return bytes.fromhex(cols[2])
    raise KeyError(f"no golden frame {name!r} in shared/golden/frames.tsv")


def crc16_ccitt_false(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    out, block = bytearray(), bytearray()
    for byte in data:
        if byte == 0:
            out += bytes([len(block) + 1]) + block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out += b"\xff" + block
                block.clear()
    return bytes(out + bytes([len(block) + 1]) + block)


def cobs_decode(data: bytes) -> bytes:
    out, i = bytearray(), 0
    while i < len(data):
        code = data[i]
        if code == 0 or i + code > len(data):
            raise ValueError(f"bad COBS code {code} at {i} of {len(data)}")
        out += data[i + 1 : i + code]
        i += code
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


def host_frame(name: str, seq: int, time_us: int = 0, payload: bytes = b"") -> bytes:
    body = struct.pack("<BHI", FRAMES[name]["id"], seq, time_us) + payload
    return cobs_encode(body + struct.pack("<H", crc16_ccitt_false(body))) + b"\x00"


def decode_payload(name: str, payload: bytes) -> dict:
    fields, offset = {}, 0
    for f in FRAMES[name]["fields"]:
        count = f.get("count", 1)
        fmt = "<" + _STRUCT_CODES[f["type"]] * count
        values = struct.unpack_from(fmt, payload, offset)
        offset += struct.calcsize(fmt)
        fields[f["name"]] = list(values) if "count" in f else values[0]
    if offset != len(payload):
        raise ValueError(f"{name}: expected {offset} payload bytes, got {len(payload)}")
    return fields


class Frame:
    def __init__(self, wire: bytes):
        body = cobs_decode(wire)
        if len(body) < 9:
            raise ValueError(f"frame of {len(body)} bytes is shorter than header + CRC")
        (crc,) = struct.unpack_from("<H", body, len(body) - 2)
        if crc != crc16_ccitt_false(body[:-2]):
            raise ValueError(f"CRC mismatch in {wire.hex()}")
        self.type_id, self.seq, self.time_us = struct.unpack_from("<BHI", body)
        self.name = TYPE_NAMES.get(self.type_id, f"type_{self.type_id}")
        self.fields = decode_payload(self.name, body[7:-2])

    def __repr__(self) -> str:
        return f"<{self.name} seq={self.seq} t={self.time_us} {self.fields}>"


class Board:
    """One board process; `step()` sends P and collects what comes back up to the S."""

    def __init__(self):
        self.proc = subprocess.Popen([str(BOARD)], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.rx = bytearray()  # UART bytes not yet ended by a delimiter
        self.frames: list[Frame] = []
        self.bad_frames: list[bytes] = []  # failed COBS/CRC/length: a frame cut by a reset
        self.logs: list[str] = []
        self.host_seq = 0
        self.last_step = self.read_step()

    def send(self, tag: bytes, payload: bytes = b"") -> None:
        self.proc.stdin.write(tag + struct.pack("<H", len(payload)) + payload)

    def read_message(self) -> tuple[bytes, bytes]:
        head = self.proc.stdout.read(3)
        if len(head) != 3:
            raise EOFError(f"board closed its stdout (exit {self.proc.poll()})")
        tag, (length,) = head[:1], struct.unpack("<H", head[1:])
        payload = self.proc.stdout.read(length)
        if tag == b"E":
            raise RuntimeError(f"board fatal: {payload.decode()}")
        return tag, payload

    def read_step(self) -> dict:
        while True:
            tag, payload = self.read_message()
            if tag == b"S":
                sim_us, c0, c1, c2, flags = struct.unpack("<Q3HB", payload)
                return {"sim_us": sim_us, "dac": [c0, c1, c2], "flags": flags}
            if tag == b"U":
                self.uart(payload)
            elif tag == b"L":
                self.logs.append(payload.decode())
            else:
                raise AssertionError(f"unexpected message {tag!r} from the board")

    def uart(self, data: bytes) -> None:
        for byte in data:
            if byte == 0 and not self.rx:
                continue  # an empty frame is line noise (the firmware sends one before booting)
            if byte == 0:
                try:
                    self.frames.append(Frame(bytes(self.rx)))
                except (ValueError, struct.error):
                    self.bad_frames.append(bytes(self.rx))
                self.rx.clear()
            else:
                self.rx.append(byte)

    def step(self, inputs_uv=(ONE_VOLT_UV,) * 8, step_us: int = STEP_US) -> dict:
        self.send(b"P", struct.pack("<I8i", step_us, *inputs_uv))
        self.proc.stdin.flush()
        self.last_step = self.read_step()
        return self.last_step

    def run(self, seconds: float, **kw) -> list[dict]:
        return [self.step(**kw) for _ in range(round(seconds * 1e6 / STEP_US))]

    def write_uart(self, data: bytes) -> None:
        self.send(b"R", data)

    def ping(self) -> None:
        self.write_uart(host_frame("ping", self.host_seq))
        self.host_seq += 1

    def fault(self, kind: int, addr: int, arg: int) -> None:
        self.send(b"F", struct.pack("<BBI", kind, addr, arg))

    def of(self, name: str, since: int = 0) -> list[Frame]:
        return [f for f in self.frames[since:] if f.name == name]

    def close(self) -> int:
        if self.proc.poll() is None:
            self.send(b"Q")
            self.proc.stdin.close()
        return self.proc.wait(timeout=10)


@pytest.fixture(scope="module", autouse=True)
def built_board():
    subprocess.run(["make", "-s", "-C", str(REPO / "sim"), "native"], check=True)


@pytest.fixture
def board():
    b = Board()
    yield b
    assert b.close() == 0
    assert b.bad_frames == []


def test_codecs_match_the_golden_frames():
    ping = golden_frame("ping")
    assert host_frame("ping", 1) == ping
    start = Frame(golden_frame("start_circular_10psi")[:-1])
    assert start.name == "start_waveform"
    assert start.fields == {"waveform": 2, "pmax_mpsi": 10000, "duration_ms": 200000, "period_ms": 10000}
    assert host_frame("start_waveform", start.seq, start.time_us, struct.pack("<BHII", 2, 10000, 200000, 10000)) == (
        golden_frame("start_circular_10psi")
    )


def test_boot_sends_step_zero_then_info(board):
    assert board.last_step == {"sim_us": 0, "dac": [UNWRITTEN] * 3, "flags": 0}
    s = board.step()
    assert s["sim_us"] == STEP_US
    assert s["dac"] == [0, 0, 0]  # begin() zeroes every DAC
    assert s["flags"] & 1
    events = board.of("event")
    assert events and events[0].fields["code"] == EVENT["boot"] and events[0].fields["arg"] == 0
    info = board.of("info")
    assert len(info) == 1
    assert info[0].fields["board"] == WIRE["enums"]["board"]["native"]
    assert info[0].fields["adc_address"] == [0x48, 0x49]
    assert info[0].fields["dac_address"] == [0x60, 0x61, 0x62]
    assert info[0].fields["tick_budget_ok"] == 1


def test_constant_inputs_give_5333_counts_at_100_hz(board):
    steps = board.run(2.0)
    assert [s["sim_us"] for s in steps] == [STEP_US * (i + 1) for i in range(200)]
    telemetry = board.of("telemetry")
    assert 199 <= len(telemetry) <= 201
    for t in telemetry:
        assert t.fields["adc_counts"] == [COUNTS_AT_1V] * 5, t
        assert t.fields["faults"] == 0, t
        assert t.fields["dac_code"] == [0, 0, 0]
    times = [t.time_us for t in telemetry]
    assert all(b - a == STEP_US for a, b in zip(times, times[1:], strict=False))
    assert not board.of("error")


def test_other_inputs_reach_their_pouches(board):
    # P1..P4 = ADC#0 AIN0..3, P5 = ADC#1 AIN0; ADC#1 AIN1..3 feed nothing. At 187.5 uV per LSB:
    # 0.5 V -> 2666.67, 1.5 V -> 8000, 2.5 V -> 13333.3, 4.5 V -> 24000, -0.1 V -> -533.3.
    inputs = (500_000, 1_500_000, 2_500_000, 4_500_000, -100_000, 9_000_000, 0, 0)
    board.run(0.2, inputs_uv=inputs)
    last = board.of("telemetry")[-1]
    assert last.fields["adc_counts"] == [2667, 8000, 13333, 24000, -533]


def test_waveform_follows_while_pinged_and_stops_without_host(board):
    board.run(0.1)
    board.write_uart(golden_frame("start_circular_10psi"))
    seen = []
    for _ in range(6):  # 3 s, a ping every 0.5 s
        seen += board.run(0.5)
        board.ping()
    acks = [a for a in board.of("ack") if a.fields["cmd_type"] == FRAMES["start_waveform"]["id"]]
    assert len(acks) == 1
    codes = [tuple(s["dac"]) for s in seen]
    assert any(c != (0, 0, 0) for c in codes)
    assert len(set(codes)) > 50  # the circular waveform moves every tick
    # The DAC models hold what the firmware says in telemetry it wrote; a tick's telemetry
    # leaves the UART in the next step.
    s = board.step()
    board.step()
    # The firmware's grid starts when its begin() is done, not on a step boundary: the last
    # tick that started before the step ended is the one whose codes the DACs hold.
    last = max((t for t in board.of("telemetry") if t.time_us < s["sim_us"]), key=lambda t: t.time_us)
    assert s["sim_us"] - last.time_us <= STEP_US
    assert last.fields["dac_code"] == s["dac"]
    assert all(t.fields["status"] & (1 << STATUS_BIT["waveform_active"]) for t in board.of("telemetry")[-250:])

    # No more pings: the host watchdog (1 s) zeroes the outputs.
    mark = len(board.frames)
    after = board.run(1.2)
    assert after[85]["dac"] != [0, 0, 0]  # 0.86 s after the last ping: still running
    zero_at = next(i for i, s in enumerate(after) if s["dac"] == [0, 0, 0])
    assert zero_at * STEP_US <= 1_000_000 + 2 * STEP_US
    assert all(s["dac"] == [0, 0, 0] for s in after[zero_at:])
    timeouts = [e for e in board.of("event", mark) if e.fields["code"] == EVENT["host_timeout"]]
    assert len(timeouts) == 1


def test_nack_on_adc1_flags_adc1_error_while_ticking_continues(board):
    board.run(0.2)
    board.fault(1, 0x49, 1)
    mark = len(board.frames)
    board.run(1.0)
    telemetry = board.of("telemetry", mark)
    assert 99 <= len(telemetry) <= 101
    for t in telemetry[1:]:  # the tick in flight when the fault came may still have read P5
        faults = t.fields["faults"]
        assert faults & (1 << FAULT_BIT["adc1_error"]), t
        assert faults & (1 << FAULT_BIT["pouch5_stale"]), t
        assert not faults & (1 << FAULT_BIT["adc0_error"]), t
        assert t.fields["adc_counts"][:4] == [COUNTS_AT_1V] * 4
    stats = board.of("stats", mark)
    assert stats and stats[-1].fields["adc_nacks"] > 0

    board.fault(1, 0x49, 0)
    mark = len(board.frames)
    board.run(0.2)
    assert board.of("telemetry", mark)[-1].fields["faults"] == 0


def test_stuck_adc0_times_out_and_recovers(board):
    board.run(0.2)
    board.fault(2, 0x48, 1)
    mark = len(board.frames)
    board.run(1.0)
    telemetry = board.of("telemetry", mark)
    # The first round waits for the conversion to its deadline (3.3 ms at 860 SPS) and reports
    # adc_timeout; every later round finds the device still converting (OS = 0) at its idle
    # check and reports adc0_error. P1..P4 stay stale throughout; P5 on ADC#1 is read.
    stale_p1_p4 = sum(1 << FAULT_BIT[f"pouch{i}_stale"] for i in range(1, 5))
    assert telemetry[1].fields["faults"] == stale_p1_p4 | (1 << FAULT_BIT["adc_timeout"])
    for t in telemetry[2:]:
        assert t.fields["faults"] == stale_p1_p4 | (1 << FAULT_BIT["adc0_error"]), t
    stats = board.of("stats", mark)
    assert stats and stats[-1].fields["adc_timeouts"] >= 1
    board.fault(2, 0x48, 0)
    mark = len(board.frames)
    board.run(0.3)
    assert board.of("telemetry", mark)[-1].fields["faults"] == 0


def test_reset_restarts_the_firmware(board):
    board.run(0.5)
    board.fault(3, 0, 0)
    mark = len(board.frames)
    s = board.step()
    assert s["sim_us"] == 510_000  # the rig's time runs on
    assert s["dac"] == [0, 0, 0]
    # A telemetry frame on the line at the power cycle may be cut short: at most one bad
    # frame. The firmware sends a delimiter before its boot event, so the fragment never
    # swallows it: the boot event and the info frame always arrive.
    assert len(board.bad_frames) <= 1
    first = board.frames[mark : mark + 2]
    assert [f.name for f in first] == ["event", "info"] and first[0].fields["code"] == EVENT["boot"]
    assert first[0].seq == 0  # a new firmware counts from 0
    assert first[0].time_us < STEP_US  # and its clock started over
    board.run(0.2)
    assert board.of("telemetry", mark)[-1].fields["adc_counts"] == [COUNTS_AT_1V] * 5
    board.bad_frames.clear()


def test_eof_on_stdin_exits_zero():
    b = Board()
    b.step()
    b.proc.stdin.close()
    assert b.proc.wait(timeout=10) == 0


def test_bad_message_is_fatal():
    b = Board()
    b.send(b"X")
    b.proc.stdin.flush()
    with pytest.raises(RuntimeError, match="unknown message tag 0x58"):
        b.read_step()
    assert b.proc.wait(timeout=10) == 1
