"""A trial on the virtual rig, scheduled on simulated time, for the acceptance tests.

:func:`run_trial` connects a client through the rig's ``socket://`` port at a fixed simulated
time and sends every host command at a fixed device time: the commands go out from the rig's
own loop (its ``on_step`` callback), after the step that ends at their time, and the callback
waits until the rig's socket has them and has the rig read them, so the firmware receives them
during the next step. Host
timing (how fast this process reads) then changes nothing the board or the twin sees: two trials
with the same arguments get the same commands at the same device times, on either backend, and
the same twin (seed, topology, P0) from the same simulated time on. What still differs between
two boards is their own timing (where the tick grid starts, how long a conversion round takes),
which is what the acceptance tests look at.
"""

from __future__ import annotations

import select
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from test_sim_rig import read_until

from pneumarc import wire
from pneumarc.link import Link, LinkStats
from pneumarc.sim.rig import StepRecord, VirtualRig

CONNECT_AT_S = 0.1  # simulated time of the connection (and so of the board's reset)


@dataclass(frozen=True)
class Command:
    """A host frame to send at device time ``at_us`` (simulated time since the reset)."""

    at_us: int
    type: str
    fields: dict = field(default_factory=dict)


def circular_trial(start_s: float, end_s: float, ping_every_s: float = 0.25, pmax_mpsi: int = 10_000,
                   period_ms: int = 10_000) -> list[Command]:
    """The paper's circular waveform from ``start_s``, pings every ``ping_every_s`` (the firmware's
    watchdog trips after 1 s of host silence) and a get_stats at ``end_s`` (device seconds)."""
    commands = [Command(round(start_s * 1e6), "start_waveform",
                        {"waveform": "circular", "pmax_mpsi": pmax_mpsi, "duration_ms": 0, "period_ms": period_ms})]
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


def run_trial(command: list[str], backend: str, commands: Sequence[Command], *, topology: str = "sealed",
              p0_psi: float = 2.0, seed: int = 5, limit_s: float = 60.0, pin_cpu: bool | None = False) -> Trial:
    """Runs ``commands`` on a fresh rig; reads until the stats frame that answers the last one.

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

    rig = VirtualRig(backend, topology, p0_psi, seed=seed, command=command, on_step=on_step, mocap=None,
                     pacing="none", log=lambda _line: None, pin_cpu=pin_cpu)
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
            frames = read_until(link, lambda f: f.type == "stats" and f.fields["rx_frames"] >= len(commands),
                                limit_s=limit_s)
            stats = link.frames.stats
        boot_us = rig.boot_us
    finally:
        rig.close()
    if pending:
        raise AssertionError(f"{len(pending)} commands were never sent")
    return Trial(backend, boot_us, frames, records, stats, sent, time.monotonic() - started)
