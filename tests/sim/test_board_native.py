"""Drives build/sim/board_native through the board-process protocol (sim/PROTOCOL.md).

Standard library (and the PyPI `cobs` package) only, through tests/sim/board_driver.py: the frame
layouts come from shared/wire_format.json, the COBS and CRC-16/CCITT-FALSE are those of
shared/wire_format.md, and the start_waveform command is the golden frame of
shared/golden/frames.tsv. Run with
    python3 -m pytest -q tests/sim/test_board_native.py
(the fixture builds the board with `make -C sim native` first).
"""

from __future__ import annotations

import struct
import subprocess

import board_driver
import pytest
from board_driver import (
    EVENT,
    FAULT_BIT,
    FRAMES,
    REPO,
    STATUS_BIT,
    STEP_US,
    UNWRITTEN,
    WIRE,
    Frame,
    golden_frame,
    host_frame,
)

BOARD = REPO / "build" / "sim" / "board_native"

# ADS1115 at +-6.144 V (the firmware's default PGA): LSB = 6.144 V / 32768 = 187.5 uV (SBAS444D
# §9.3.3), so 1.0 V reads round(5333.33) = 5333.
COUNTS_AT_1V = 5333


class Board(board_driver.Board):
    """One board_native process; a frame that does not decode lands in bad_frames (the board
    fixture fails the test on any)."""

    def __init__(self):
        super().__init__([BOARD], strict=False, timeout_s=10)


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
