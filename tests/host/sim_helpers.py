"""Helpers of the virtual rig's tests: frames read from the rig's port, the ADC counts that
shared/calibration.md expects, a NatNet frame decoder written from OptiTrack's layout, and a
trial scheduled on simulated time for the acceptance tests (:func:`run_trial`).
"""

from __future__ import annotations

import select
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pneumarc import wire
from pneumarc.link import Link, LinkStats
from pneumarc.sim.rig import StepRecord, VirtualRig

REPO = Path(__file__).resolve().parents[2]

CONNECT_AT_S = 0.1  # simulated time of the connection (and so of the board's reset)


# --- frames from the rig's port, its mocap stream, the ADC counts ------------------------------
def expected_counts(psi: float) -> int:
    """calibration.md: V = 0.5 V + psi * 4 V / 30 psi, sent in whole microvolts; 187.5 uV per count."""
    microvolts = round((0.5 + psi * 4.0 / 30.0) * 1e6)
    return round(microvolts / 187.5)


def free_udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def read_until(link: Link, done: Callable[[wire.Frame], bool], limit_s: float = 30.0) -> list[wire.Frame]:
    frames: list[wire.Frame] = []
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        frame = link.frames.read_frame()
        if frame is None:
            continue
        frames.append(frame)
        if done(frame):
            return frames
    raise AssertionError(f"gave up after {limit_s} s of wall time; last frames: {frames[-3:]}")


def telemetry_until(device_s: float) -> Callable[[wire.Frame], bool]:
    return lambda f: f.type == "telemetry" and f.time_us >= device_s * 1e6


def start_circular(link: Link) -> wire.Frame:
    return link.commands.send("start_waveform", waveform="circular", pmax_mpsi=10_000, duration_ms=0, period_ms=10_000)


def decode_natnet_frame(packet: bytes, major: int, minor: int) -> dict:
    """Frame of data (message 7) per OptiTrack's NatNet SDK 4.1 client, for a frame that carries
    rigid bodies only; the other sections must be empty."""
    message_id, size = struct.unpack_from("<HH", packet)
    assert message_id == 7 and size == len(packet) - 4
    off = 4
    sized = (major, minor) >= (4, 1)

    def section() -> int:
        nonlocal off
        (count,) = struct.unpack_from("<i", packet, off)
        off += 8 if sized else 4
        return count

    (frame,) = struct.unpack_from("<i", packet, off)
    off += 4
    assert section() == 0  # marker sets
    assert section() == 0  # legacy other markers
    bodies = {}
    for _ in range(section()):
        rb_id, x, y, z, qx, qy, qz, qw, _err, params = struct.unpack_from("<i3f4ffh", packet, off)
        off += 38
        bodies[rb_id] = ((x, y, z), (qx, qy, qz, qw), bool(params & 1))
    assert section() == 0  # skeletons
    if sized:
        assert section() == 0  # assets
    for _ in range(3):  # labeled markers, force plates, devices
        assert section() == 0
    _timecode, _sub, timestamp = struct.unpack_from("<IId", packet, off)
    off += 16
    stamps = struct.unpack_from("<QQQ", packet, off)
    off += 24
    if major >= 4:
        off += 8  # precision timestamp
    off += 2  # params
    assert off == len(packet)
    return {"frame": frame, "bodies": bodies, "timestamp": timestamp, "stamps": stamps}


# --- a trial scheduled on simulated time --------------------------------------------------------


@dataclass(frozen=True)
class Command:
    """A host frame to send at device time ``at_us`` (simulated time since the reset)."""

    at_us: int
    type: str
    fields: dict = field(default_factory=dict)


def circular_trial(
    start_s: float, end_s: float, ping_every_s: float = 0.25, pmax_mpsi: int = 10_000, period_ms: int = 10_000
) -> list[Command]:
    """The paper's circular waveform from ``start_s``, pings every ``ping_every_s`` (the firmware's
    watchdog trips after 1 s of host silence) and a get_stats at ``end_s`` (device seconds)."""
    commands = [
        Command(
            round(start_s * 1e6),
            "start_waveform",
            {"waveform": "circular", "pmax_mpsi": pmax_mpsi, "duration_ms": 0, "period_ms": period_ms},
        )
    ]
    step_us = round(ping_every_s * 1e6)
    commands += [Command(t, "ping") for t in range(step_us, round(end_s * 1e6), step_us)]
    commands.append(Command(round(end_s * 1e6), "get_stats"))
    return sorted(commands, key=lambda c: c.at_us)


@dataclass
class Trial:
    """Everything one trial produced."""

    backend: str
    boot_us: int
    frames: list[wire.Frame]
    records: list[StepRecord]  # every plant step, the board's power-on boot and the pre-roll included
    link: LinkStats
    sent: list[wire.Frame]  # the host frames, as sent
    wall_s: float

    @property
    def info(self) -> wire.Frame:
        return next(f for f in self.frames if f.type == "info")

    @property
    def telemetry(self) -> list[wire.Frame]:
        return [f for f in self.frames if f.type == "telemetry"]

    def plant_at(self) -> dict[int, StepRecord]:
        """The plant by device time: the ADCs see ``plant_at()[d]`` during the step from ``d``
        (``d = 0``: the state when the board was reset, the pre-roll's last step)."""
        return {r.sim_us - self.boot_us: r for r in self.records if r.sim_us >= self.boot_us}


def run_trial(
    command: list[str],
    backend: str,
    commands: Sequence[Command],
    *,
    topology: str = "sealed",
    p0_psi: float = 2.0,
    seed: int = 5,
    limit_s: float = 60.0,
    pin_cpu: bool | None = False,
) -> Trial:
    """Runs ``commands`` on a fresh rig; reads until the stats frame that answers the last one.

    It connects a client through the rig's ``socket://`` port at a fixed simulated time and sends
    every host command at a fixed device time: the commands go out from the rig's own loop (its
    ``on_step`` callback), after the step that ends at their time, and the callback waits until the
    rig's socket has them and has the rig read them, so the firmware receives them during the next
    step. Host timing (how fast this process reads) then changes nothing the board or the twin sees:
    two trials with the same arguments get the same commands at the same device times, on either
    backend, and the same twin (seed, topology, P0) from the same simulated time on. What still
    differs between two boards is their own timing (where the tick grid starts, how long a
    conversion round takes), which is what the acceptance tests look at.

    ``pin_cpu`` is False by default, unlike the rig's own default for the native board:
    shared_cpu() gives every rig on the machine the same (last) CPU, so with other rigs running
    (a colleague's benchmark, pytest -n) a pinned native trial took 10-30 s of wall time here
    against 1.1-1.5 s unpinned."""
    if not commands or commands[-1].type != "get_stats":
        raise ValueError("a trial ends with get_stats, whose answer ends the reading")
    pending = list(commands)
    records: list[StepRecord] = []
    sent: list[wire.Frame] = []
    state: dict = {"rig": None, "link": None, "device_us": 0}

    def on_step(record: StepRecord) -> None:
        records.append(record)
        rig, link = state["rig"], state["link"]
        if rig is None or link is None or not rig.serial.connected:
            return  # the board's power-on boot and the pre-roll: nobody listens yet
        state["device_us"] = record.device_us
        due = False
        while pending and pending[0].at_us <= record.device_us:
            c = pending.pop(0)
            sent.append(link.commands.send(c.type, c.fields))
            due = True
        if due:  # loopback: this is at once, but the next step must not start before the rig has the bytes
            select.select(rig.serial.read_fds(), [], [], 2.0)
            rig._io(0.0)  # and has read them: unpaced, its own poll waits for the end of a 5-step batch

    rig = VirtualRig(
        backend,
        topology,
        p0_psi,
        seed=seed,
        command=command,
        on_step=on_step,
        mocap=None,
        pacing="none",
        log=lambda _line: None,
        pin_cpu=pin_cpu,
    )
    state["rig"] = rig
    started = time.monotonic()
    try:
        errors: list[BaseException] = []

        def preroll() -> None:
            try:
                rig.serve(until_s=CONNECT_AT_S)
            except BaseException as e:  # re-raised below
                errors.append(e)

        # The pre-roll brings both backends to the same simulated time, whatever their boot took.
        thread = threading.Thread(target=preroll, name="rig-preroll")
        thread.start()
        thread.join()
        if errors:
            raise errors[0]
        assert rig.sim_us == round(CONNECT_AT_S * 1e6), rig.sim_us
        with Link.open(rig.serial_url, timeout=0.5, clock_us=lambda: state["device_us"]) as link:
            state["link"] = link
            rig.start()  # its first step accepts the client and resets the board
            # The answer to the last command: rx_frames counts the get_stats too. (Not by time: the
            # simavr board's clock runs about 1.1 ms behind simulated time since the reset.)
            frames = read_until(
                link, lambda f: f.type == "stats" and f.fields["rx_frames"] >= len(commands), limit_s=limit_s
            )
            stats = link.frames.stats
        boot_us = rig.boot_us
    finally:
        rig.close()
    if pending:
        raise AssertionError(f"{len(pending)} commands were never sent")
    return Trial(backend, boot_us, frames, records, stats, sent, time.monotonic() - started)


def build_native_board(include: Path, out: Path, image: str = "libboard_native.so") -> Path:
    """The native board (``image``: the library the rig loads, or the process ``board_native``)
    built by ``make -C sim`` into ``out`` against the readout_weights.h in ``include``."""
    make = ["make", "-s", "-j2", "-C", str(REPO / "sim")]
    done = subprocess.run(
        [*make, f"OUT={out}", f"SIM_CXX=g++ -iquote {include}", f"{out}/{image}"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return out / image
