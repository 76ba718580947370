"""How fast the virtual rig runs, and where its time goes (``host sim --bench SECONDS``).

Each backend against the target of :data:`TARGETS`, beside the twin alone replaying the same
DAC codes (:func:`bench`; ``sim/README.md`` has the figures of this machine).
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from dataclasses import dataclass

from pneumarc.errors import PneumaError
from pneumarc.sim.board import BACKENDS, Backend
from pneumarc.sim.plant import STEP_US, Plant, Topology
from pneumarc.sim.rig import MocapOptions, StepRecord, VirtualRig

_PING_EVERY_BYTES = 1000  # ~0.3 s of telemetry: well inside the firmware's 1 s watchdog
# The client reads what has arrived every 5 ms of wall time, as a host that decodes in batches
# does; 0 reads on every arrival (at 9x real time, ~900 wake-ups a second on a 2-core machine).
CLIENT_POLL_S = 0.005
# The virtual rig's targets: the native backend adds at most 20 % to the twin's own cost, and
# the avr backend runs at least 3x real time.
TARGETS = {"native": ("adds", 0.20), "avr": ("speed", 3.0)}
CHUNK_S = 0.5  # simulated seconds of the rig between two replays of the twin alone (see above)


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
    start = wire.encode_frame(
        "start_waveform", 0, 0, {"waveform": "circular", "pmax_mpsi": 10_000, "duration_ms": 0, "period_ms": 10_000}
    )
    return start, wire.encode_frame("ping", 1, 0, {})


# The client runs in its own process, as a host does: a thread here would compete with the
# loop for the GIL and charge its waits to the board.
_CLIENT = """
import socket, sys, time
port, start, ping, every = int(sys.argv[1]), bytes.fromhex(sys.argv[2]), bytes.fromhex(sys.argv[3]), int(sys.argv[4])
poll_s, mocap_port = float(sys.argv[5]), int(sys.argv[6])
udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the mocap stream, read as a host reads it
udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
udp.bind(("127.0.0.1", mocap_port))
udp.setblocking(False)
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
        while True:
            try:
                udp.recv(65536)
            except BlockingIOError:
                break
        since += len(data)
        if ping and since >= every:
            s.sendall(ping)
            since = 0
"""


def _start_client(port: int, poll_s: float, mocap_port: int) -> subprocess.Popen:
    start, ping = _client_frames()
    return subprocess.Popen(
        [
            sys.executable,
            "-c",
            _CLIENT,
            str(port),
            start.hex(),
            ping.hex(),
            str(_PING_EVERY_BYTES),
            str(poll_s),
            str(mocap_port),
        ]
    )


def _replay(plant: Plant, codes: list[tuple[int, int, int]]) -> float:
    """Wall seconds the twin alone takes to step through ``codes``."""
    t0 = time.perf_counter()
    for c in codes:
        plant.step(c)
    return time.perf_counter() - t0


def bench(
    backend: Backend,
    sim_s: float = 20.0,
    topology: Topology = "sealed",
    p0_psi: float = 2.0,
    seed: int | None = 0,
    client_poll_s: float = CLIENT_POLL_S,
) -> BenchResult:
    """Runs one backend for ``sim_s`` simulated seconds.

    The rig runs as fast as it can (``pacing="none"``) with a client process that starts the
    paper's circular waveform at 10 psi, pings the firmware to keep its watchdog fed and reads
    everything, the mocap stream's datagrams included (sent to a port nobody reads, each would
    also cost the kernel an ICMP error: a host reads them). The loop's time is split into the
    twin's own ``step`` calls, the board (native: the firmware's step in this process and the
    decoding of its answer; avr: writing the step to the simavr process and reading its answer,
    i.e. what of simavr's step the twin's, run meanwhile, does not hide) and the rest (sockets,
    framing, mocap, the loop itself).

    The rig and a second twin take turns, ``CHUNK_S`` of simulated time at a time: after each
    chunk of the rig, the second twin (carried on from its own previous chunk, so that it
    replays the whole run's codes in order from the same start as the rig's twin) replays that
    chunk's codes alone. On a shared 2-vCPU VM the twin's own speed drifts by 10-30 % within
    seconds as the neighbours come and go; taking turns every half second of simulated time
    (30-40 ms of wall time) puts the rig and the twin alone under the same conditions. The 0.2 s
    that the board holds still after the client connects (``CONNECT_SETTLE_S``, once per
    connection, idle) is not timed.
    """
    codes: list[tuple[int, int, int]] = []

    def keep(record: StepRecord) -> None:
        codes.append(record.dac_codes)

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # a free port for the client's mocap
        probe.bind(("127.0.0.1", 0))
        data_port = probe.getsockname()[1]
    rig = VirtualRig(
        backend,
        topology,
        p0_psi,
        seed=seed,
        pacing="none",
        on_step=keep,
        log=lambda _line: None,
        mocap=MocapOptions(data_port=data_port, command_port=0),
    )
    client = _start_client(rig.serial.port, client_poll_s, data_port)
    replay = Plant(topology, p0_psi, seed=seed)
    alone = 0.0
    wall = 0.0
    try:
        while rig.serial.connections == 0:  # the rig steps from the client's connection on
            rig._io(0.05)
            if client.poll() is not None:
                raise PneumaError("bench: the TCP client could not connect")
        # The board holds still for CONNECT_SETTLE_S after a connect (a bootloader's pause): idle
        # wall time once per connection, not a cost of the steps, so it is not timed.
        while (hold := rig._pace.stall_until - time.monotonic()) > 0:
            rig._io(hold)
        codes.clear()
        first_step = rig.stats.steps
        board0, twin0 = rig.stats.board_s, rig.stats.twin_s
        end_s = rig.sim_time_s + sim_s
        while rig.sim_time_s < end_s - 1e-9:
            t0 = time.perf_counter()
            rig.serve(until_s=min(rig.sim_time_s + CHUNK_S, end_s))
            wall += time.perf_counter() - t0
            alone += _replay(replay, codes)
            codes.clear()
        steps = rig.stats.steps - first_step
        board_s, twin_s = rig.stats.board_s - board0, rig.stats.twin_s - twin0
    finally:
        rig.close()
        try:
            client.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            client.kill()
    return BenchResult(backend, steps * STEP_US / 1e6, wall, steps, twin_s, board_s, alone)


def bench_report(sim_s: float = 20.0, topology: Topology = "sealed", p0_psi: float = 2.0, seed: int | None = 0) -> str:
    """Both backends, one line each (a backend that cannot be built says why)."""
    lines = [
        f"virtual rig benchmark: {sim_s:g} s simulated per backend, {topology}, P0 = {p0_psi:g} psi, "
        "circular waveform at 10 psi, mocap at 100 Hz"
    ]
    verdicts = []
    for backend in BACKENDS:
        try:
            result = bench(backend, sim_s, topology, p0_psi, seed)
        except PneumaError as e:
            lines.append(f"{backend:6s}  not run: {e}")
            continue
        lines.append(result.line())
        verdicts.append(target_verdict(result))
    if verdicts:
        lines.append("targets: " + "; ".join(verdicts))
    return "\n".join(lines)


def target_verdict(result: BenchResult) -> str:
    """The result against its backend's target, e.g. ``native adds at most 20 % (+13 %): met``."""
    kind, limit = TARGETS[result.backend]
    if kind == "adds":
        met = result.added_to_twin <= limit
        return f"{result.backend} adds at most {limit:.0%} ({result.added_to_twin:+.0%}): {'met' if met else 'NOT met'}"
    met = result.realtime_multiple >= limit
    return (
        f"{result.backend} at least {limit:g}x real time ({result.realtime_multiple:.1f}x): "
        f"{'met' if met else 'NOT met'}"
    )
