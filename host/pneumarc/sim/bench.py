"""How fast the virtual rig runs, and where its time goes (``host sim --bench SECONDS``).

For each backend, a rig runs ``SECONDS`` of simulated time as fast as it can (``pacing="none"``)
with a TCP client that starts the paper's circular waveform at 10 psi, pings the firmware to
keep its watchdog fed and reads everything, and with the mocap stream on. The loop's time is
split into the twin's ``step`` calls, the board step (the board process and the pipes to it;
with the pipelined loop, only what the board takes beyond the twin's step it overlaps) and
the rest (sockets, framing, mocap). Then the twin alone replays the same DAC codes, so
the report can say what the rig adds to the twin's own cost.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

from pneumarc.errors import PneumaError
from pneumarc.sim.board import BACKENDS
from pneumarc.sim.plant import STEP_US, Plant
from pneumarc.sim.rig import MocapOptions, StepRecord, VirtualRig

_PING_EVERY_BYTES = 1000  # ~0.3 s of telemetry: well inside the firmware's 1 s watchdog
# The client reads what has arrived every 5 ms of wall time, as a host that decodes in batches
# does; 0 reads on every arrival (at 9x real time, ~900 wake-ups a second on a 2-core machine).
CLIENT_POLL_S = 0.005


@dataclass(frozen=True)
class BenchResult:
    backend: str
    sim_s: float
    wall_s: float
    steps: int
    twin_s: float
    board_s: float
    twin_alone_s: float

    @property
    def realtime_multiple(self) -> float:
        return self.sim_s / self.wall_s

    @property
    def added_to_twin(self) -> float:
        """(rig wall time - twin alone) / twin alone."""
        return (self.wall_s - self.twin_alone_s) / self.twin_alone_s

    def line(self) -> str:
        per = 1e6 / self.steps
        rest = self.wall_s - self.twin_s - self.board_s
        return (
            f"{self.backend:6s}  {self.realtime_multiple:6.1f}x real time  ({self.sim_s:g} s simulated in "
            f"{self.wall_s:.2f} s)  per step: twin {self.twin_s * per:6.0f} us ({self.twin_s / self.wall_s:4.0%}), "
            f"board {self.board_s * per:6.0f} us ({self.board_s / self.wall_s:4.0%}), "
            f"rest {rest * per:5.0f} us ({rest / self.wall_s:4.0%});  twin alone {self.twin_alone_s * per:4.0f} us "
            f"per step: the rig adds {self.added_to_twin:+.0%}"
        )


def _client_frames() -> tuple[bytes, bytes]:
    try:
        from pneumarc import wire
    except ImportError:  # the host codec is not there: an idle firmware still streams telemetry
        return b"", b""
    start = wire.encode_frame("start_waveform", 0, 0,
                              {"waveform": "circular", "pmax_mpsi": 10_000, "duration_ms": 0, "period_ms": 10_000})
    return start, wire.encode_frame("ping", 1, 0, {})


# The client runs in its own process, as a host does: a thread here would compete with the
# loop for the GIL and charge its waits to the board.
_CLIENT = """
import socket, sys, time
port, start, ping, every = int(sys.argv[1]), bytes.fromhex(sys.argv[2]), bytes.fromhex(sys.argv[3]), int(sys.argv[4])
poll_s = float(sys.argv[5])
with socket.create_connection(("127.0.0.1", port)) as s:
    if start:
        s.sendall(start)
    since = 0
    while True:
        if poll_s:
            time.sleep(poll_s)
        try:
            data = s.recv(1 << 20)
        except OSError:  # the rig closed the port
            break
        if not data:
            break
        since += len(data)
        if ping and since >= every:
            s.sendall(ping)
            since = 0
"""


def _start_client(port: int, poll_s: float) -> subprocess.Popen:
    start, ping = _client_frames()
    return subprocess.Popen([sys.executable, "-c", _CLIENT, str(port), start.hex(), ping.hex(), str(_PING_EVERY_BYTES),
                             str(poll_s)])


def bench(backend: str, sim_s: float = 20.0, topology: str = "sealed", p0_psi: float = 2.0,
          seed: int | None = 0, client_poll_s: float = CLIENT_POLL_S) -> BenchResult:
    """Runs one backend for ``sim_s`` simulated seconds; see the module docstring."""
    codes: list[tuple[int, int, int]] = []

    def keep(record: StepRecord) -> None:
        codes.append(record.dac_codes)

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # a free port nobody listens on
        probe.bind(("127.0.0.1", 0))
        data_port = probe.getsockname()[1]
    rig = VirtualRig(backend, topology, p0_psi, seed=seed, pacing="none", on_step=keep, log=lambda _line: None,
                     mocap=MocapOptions(data_port=data_port, command_port=0))
    client = _start_client(rig.serial.port, client_poll_s)
    try:
        while rig.serial.connections == 0:  # the rig steps from the client's connection on
            rig._io(0.05)
            if client.poll() is not None:
                raise PneumaError("bench: the TCP client could not connect")
        codes.clear()
        first_step = rig.stats.steps
        board0, twin0 = rig.stats.board_s, rig.stats.twin_s
        t0 = time.perf_counter()
        rig.serve(until_s=rig.sim_time_s + sim_s)
        wall = time.perf_counter() - t0
        steps = rig.stats.steps - first_step
        board_s, twin_s = rig.stats.board_s - board0, rig.stats.twin_s - twin0
    finally:
        rig.close()
        try:
            client.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            client.kill()
    alone = math.inf
    for _ in range(2):  # the faster of two replays: the machine may be busy with something else
        plant = Plant(topology, p0_psi, seed=seed)
        t0 = time.perf_counter()
        for c in codes:
            plant.step(c)
        alone = min(alone, time.perf_counter() - t0)
    return BenchResult(backend, steps * STEP_US / 1e6, wall, steps, twin_s, board_s, alone)


def bench_report(sim_s: float = 20.0, topology: str = "sealed", p0_psi: float = 2.0, seed: int | None = 0) -> str:
    """Both backends, one line each (a backend that cannot be built says why)."""
    lines = [f"virtual rig benchmark: {sim_s:g} s simulated per backend, {topology}, P0 = {p0_psi:g} psi, "
             "circular waveform at 10 psi, mocap at 100 Hz"]
    for backend in BACKENDS:
        try:
            lines.append(bench(backend, sim_s, topology, p0_psi, seed).line())
        except PneumaError as e:
            lines.append(f"{backend:6s}  not run: {e}")
    return "\n".join(lines)
