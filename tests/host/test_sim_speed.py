"""``speed=X`` (``host sim --speed X``): the virtual rig at a steady multiple of real time.

A host that aligns telemetry and mocap by receive time needs the steps to come at a steady
wall-clock pace: 10 ms of simulated time per ``10 ms / X``. These tests run the native board
and look at the pace from both sides, the rig's steps and a client reading the socket in its
own process (as a host does; a thread here would share the GIL with the loop). The bounds are
loose, as the machine running the tests may be busy with other work: a rig that does not pace
runs the native board at 7-12x real time here, one that paces at 4x cannot run faster than
4x, and a loaded machine may not reach it.
"""

from __future__ import annotations

import json
import math
import signal
import statistics
import subprocess
import sys
import time

import pytest

from pneumarc.errors import PneumaError
from pneumarc.sim.rig import MocapOptions, StepRecord, VirtualRig, check_speed
from pneumarc.sim.spawn import host_sim
from sim_helpers import decode_natnet_frame, free_udp_socket

SPEED = 4.0
STEP_S = 0.01
RESYNC_SLACK_S = 0.3  # a paced loop resyncs 0.2 s behind (pacing.RESYNC_BEHIND_S); + a slow step

# Reads the serial port for a while and prints when each read returned and how many bytes it got.
CLIENT = """
import json, socket, sys, time
port, seconds = int(sys.argv[1]), float(sys.argv[2])
reads = []
with socket.create_connection(("127.0.0.1", port)) as s:
    s.settimeout(0.5)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            data = s.recv(1 << 16)
        except TimeoutError:
            continue
        if not data:
            break
        reads.append((time.monotonic(), len(data)))
print(json.dumps(reads))
"""


def paced_rig(
    native: list[str], speed: float, log: list[str] | None = None, **kwargs
) -> tuple[VirtualRig, list[tuple[float, StepRecord, int]]]:
    """A rig at ``speed`` whose steps land in the returned list as (wall time, record, resyncs
    so far)."""
    steps: list[tuple[float, StepRecord, int]] = []
    made: list[VirtualRig] = []

    def on_step(record: StepRecord) -> None:  # the first steps run in the constructor: no stats yet
        steps.append((time.monotonic(), record, made[0].stats.pace_resyncs if made else 0))

    rig = VirtualRig(
        "native",
        "sealed",
        2.0,
        seed=3,
        command=native,
        speed=speed,
        mocap=MocapOptions(data_port=9, command_port=0),  # discard port: nobody listens
        on_step=on_step,
        log=(log.append if log is not None else lambda _line: None),
        **kwargs,
    )
    made.append(rig)
    return rig, steps


def pace_bounds(wall_s: float, behind_at_start_s: float = RESYNC_SLACK_S) -> tuple[float, float]:
    """The rates a loop paced at SPEED can show over ``wall_s``: it is never ahead of its pace,
    and, as long as it does not resync, never more than 0.2 s behind it (plus a step that a busy
    machine may stretch): at most ``behind_at_start_s`` behind at the start and on time at the
    end, or on time at the start and that far behind at the end."""
    return SPEED * (wall_s - RESYNC_SLACK_S) / wall_s, SPEED * (wall_s + behind_at_start_s + STEP_S) / wall_s


def test_speed_4_runs_a_step_every_2_5_ms_for_a_client(native: list[str]) -> None:
    log: list[str] = []
    rig, steps = paced_rig(native, SPEED, log)
    try:
        rig.start()
        client = subprocess.run(
            [sys.executable, "-c", CLIENT, str(rig.serial.port), "3.0"],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        )
    finally:
        rig.close()
    reads = json.loads(client.stdout)
    assert rig.stats.client_connects == 1
    # The rig's side: from 0.2 s after the connect (the board's reset and settle) to the end.
    connected = [(wall, r) for wall, r, _ in steps if r.sim_us >= rig.boot_us + 200_000]
    (wall0, first), (wall1, last) = connected[0], connected[-1]
    rate = (last.sim_us - first.sim_us) / 1e6 / (wall1 - wall0)
    slowest, fastest = pace_bounds(wall1 - wall0)
    assert rate < fastest, f"{rate:.2f}x real time, asked for {SPEED:g}x"
    kept = rig.stats.pace_resyncs == 0
    if kept:  # the machine kept the pace (on a busy one it may not: then it must have said so)
        assert rate > slowest, f"{rate:.2f}x real time, asked for {SPEED:g}x, and no resync"
        spacing = statistics.median(b[0] - a[0] for a, b in zip(connected, connected[1:], strict=False))
        assert spacing == pytest.approx(STEP_S / SPEED, rel=0.25), "the rig's steps"
    else:
        assert any("cannot keep 4x real time" in line for line in log), log
    # The client's side: a paced rig releases the bytes of each fifth of a step when it is due,
    # so the bytes arrive spread over the step, never bunched into one read per several steps.
    times = [t for t, _n in reads if t >= wall0]
    assert len(times) > 0.5 * len(connected), "most steps reach the client in a read of their own"
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    if kept:
        assert statistics.median(gaps) <= 1.2 * STEP_S / SPEED, "the client's reads"
    # ...at the firmware's own byte rate times the rig's: 100 telemetry frames of 33 bytes (35 with
    # COBS and the delimiter) and one 65-byte stats frame (67) per simulated second.
    got = sum(n for t, n in reads if times[0] < t <= times[-1])
    in_window = [r.sim_us for wall, r in connected if times[0] <= wall <= times[-1]]
    rig_rate = (in_window[-1] - in_window[0]) / 1e6 / (times[-1] - times[0])
    assert got / (times[-1] - times[0]) == pytest.approx(rig_rate * (100 * 35 + 67), rel=0.25)


def test_a_stall_while_paced_resumes_the_pace_without_catching_up(native: list[str]) -> None:
    rig, steps = paced_rig(native, SPEED)  # no client: paced all the same
    stall_at_us = 1_000_000
    try:
        rig.stall(0.4, at_s=stall_at_us / 1e6)
        rig.serve(until_s=5.0)
    finally:
        rig.close()
    # The step that starts at the stall's time still runs; the next one waits 0.4 s of wall time.
    gap, resumed = max((b[0] - a[0], i + 1) for i, (a, b) in enumerate(zip(steps, steps[1:], strict=False)))
    assert gap >= 0.39 and steps[resumed][1].sim_us == stall_at_us + 20_000
    assert steps[resumed][2] == steps[resumed - 1][2], "a stall is not the machine falling behind"
    # The pace starts over where the rig goes on: never ahead of it, so no burst to catch up the
    # 0.4 s (1.6 s of simulated time at 4x); and not behind it either unless the machine is busy.
    (wall0, first, _), (wall1, last, resyncs) = steps[resumed], steps[-1]
    rate = (last.sim_us - first.sim_us) / 1e6 / (wall1 - wall0)
    slowest, fastest = pace_bounds(wall1 - wall0, behind_at_start_s=0.0)
    assert rate < fastest, f"{rate:.2f}x after the stall: the pace must not rush to make up for it"
    if resyncs == steps[resumed][2]:
        assert rate > slowest, f"{rate:.2f}x after the stall, asked for {SPEED:g}x, and no resync"


def test_a_pace_the_machine_cannot_keep_is_counted_and_said_once(native: list[str]) -> None:
    log: list[str] = []
    rig, _steps = paced_rig(native, 1000.0, log)  # about a hundred times what the machine can do
    try:
        t0 = time.monotonic()
        rig.serve(until_s=15.0)  # 0.9-3 s of wall time (more on a busy machine): 0.2 s behind a few times
        wall = time.monotonic() - t0
    finally:
        rig.close()
    assert rig.stats.pace_resyncs >= 2
    warnings = [line for line in log if "cannot keep" in line]
    assert 1 <= len(warnings) <= 1 + wall // 5.0, f"at most one line every 5 s, {wall:.1f} s: {log}"
    assert rig.stats.pace_resyncs > len(warnings)
    running = float(warnings[0].split("(running ")[1].split("x)")[0])
    assert warnings[0].startswith("virtual rig: cannot keep 1000x real time (running ")
    assert 0.0 < running < 30.0, f"{running}x: the rate it did reach (below 1x on a busy machine)"


@pytest.mark.parametrize("speed", [0, -1, math.nan, math.inf, "fast"])
def test_a_bad_speed_is_one_error_naming_the_range(speed: object) -> None:
    with pytest.raises(PneumaError, match=r"out of range: expected a multiple of real time above 0 and finite"):
        check_speed(speed)
    with pytest.raises(PneumaError, match=r"out of range"):
        VirtualRig("native", "sealed", 2.0, speed=speed, command=["/nonexistent"], mocap=None)  # before any board


def test_speed_and_pacing_agree(native: list[str]) -> None:
    with pytest.raises(PneumaError, match="contradicts pacing 'none'"):
        VirtualRig("native", "sealed", 2.0, speed=2, pacing="none", command=native, mocap=None)
    with pytest.raises(PneumaError, match="realtime is speed 1"):
        VirtualRig("native", "sealed", 2.0, speed=2, pacing="realtime", command=native, mocap=None)
    rig = VirtualRig("native", "sealed", 2.0, pacing="realtime", command=native, mocap=None, log=lambda _line: None)
    try:
        assert rig.speed == 1.0
    finally:
        rig.close()


def test_host_sim_speed_paces_the_mocap_stream(native: list[str]) -> None:
    """``host sim --speed 4`` with nobody on the serial port: the frames' mocap clock runs at
    4x the wall clock (without --speed the rig would run at real time here)."""
    udp = free_udp_socket()
    try:
        with host_sim(speed=4.0, mocap_port=udp.getsockname()[1]) as sim:
            udp.settimeout(5.0)
            udp.recv(65536)
            frames: list[tuple[float, float]] = []
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                packet = udp.recv(65536)
                frames.append((time.monotonic(), decode_natnet_frame(packet, 4, 1)["timestamp"]))
            sim.proc.send_signal(signal.SIGTERM)
            assert sim.proc.wait(timeout=10) == 0
            stderr = sim.stderr()
    finally:
        udp.close()
    (wall0, mocap0), (wall1, mocap1) = frames[0], frames[-1]
    rate = (mocap1 - mocap0) / (wall1 - wall0)
    slowest, fastest = pace_bounds(wall1 - wall0)
    assert rate < fastest, f"{rate:.2f}x real time, asked for 4x"
    if "host sim: virtual rig: cannot keep 4x real time (running " not in stderr:  # a busy machine says so
        assert rate > slowest, f"{rate:.2f}x real time, asked for 4x, and no warning: {stderr}"


@pytest.mark.parametrize("speed", [SPEED, 1000.0], ids=["kept", "not kept"])
def test_a_paced_rig_serves_a_new_client_after_a_pulled_cable_and_keeps_mocap_in_order(
    native: list[str], speed: float
) -> None:
    """Only an unpaced rig batches its output: a paced one whose client left (which restarts its
    pace) still sends each mocap frame in order and still looks at its sockets every step, so a
    client plugging in again is served, also at a pace the machine cannot keep."""
    from pneumarc.link import Link

    udp = free_udp_socket()
    rig = VirtualRig(
        "native",
        "sealed",
        2.0,
        seed=3,
        command=native,
        speed=speed,
        log=lambda _line: None,
        mocap=MocapOptions(data_port=udp.getsockname()[1], command_port=0),
    )
    rig.start()
    try:
        for _ in range(2):
            with Link.open(rig.serial_url, timeout=0.5) as link:
                deadline = time.monotonic() + 10.0
                # Telemetry, not the boot frames: a loaded machine may take longer to open the
                # port than the board's 0.2 s settle, and pyserial's open() drops what came before.
                while (frame := link.frames.read_frame()) is None or frame.type != "telemetry":
                    assert time.monotonic() < deadline, "the rig did not serve the client"
                rig.unplug()
                time.sleep(0.3)
        time.sleep(0.2)
    finally:
        rig.close()
    numbers = []
    while True:
        try:
            numbers.append(decode_natnet_frame(udp.recv(65536), 4, 1)["frame"])
        except BlockingIOError:
            break
    udp.close()
    assert len(numbers) > 20
    # Strictly increasing (the socket's buffer may drop frames at 1000x, never reorder them).
    assert all(a < b for a, b in zip(numbers, numbers[1:], strict=False)), "mocap frames out of order"
