"""The virtual rig's wall-clock pace: when its next step is due (``sim/README.md``, "Time").

:class:`Pace` keeps a rig at its speed, holds it for a client that does not read and for a stall,
falls back to real time for a hung or a silent client, and starts over when it falls behind.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Literal

from pneumarc.errors import PneumaError
from pneumarc.sim.serial_server import SerialServer

Pacing = Literal["auto", "realtime", "none"]
PACINGS: tuple[str, ...] = ("auto", "realtime", "none")
Fallback = Literal["hung", "silent"]
RESYNC_BEHIND_S = 0.2  # paced: further behind than this (wall time), stop trying to catch up
PACE_WARNING_EVERY_S = 5.0  # wall time between two "cannot keep the pace" log lines
IDLE_WAIT_S = 0.05  # the longest wait between two looks at the sockets
# An unpaced rig runs ahead of its client's latest bytes by at most this much simulated time,
# half the firmware's 1 s host watchdog, then at real time until the client sends again: a
# host that falls silent (a stalled process, a loaded PC) is timed by the wall clock, as on the
# bench, however much faster than real time the rig ran before.
HOST_LEAD_US = 500_000


def check_speed(speed: float, what: str = "speed") -> float:
    """``speed`` as a float if it is a pace (0 < speed < inf), else a PneumaError naming the range."""
    try:
        value = float(speed)
    except (TypeError, ValueError):
        value = math.nan
    if not 0.0 < value < math.inf:
        shown = f"{value:g}" if not math.isnan(value) or isinstance(speed, float) else repr(speed)
        raise PneumaError(
            f"{what} {shown} is out of range: expected a multiple of real time above 0 and finite (e.g. 0.5, 1, 4)"
        )
    return value


class Pace:
    """When the rig's steps are due on the wall clock.

    ``speed``: the multiple of real time to keep, client or not (None: as fast as the client
    reads, real time without one; with ``pacing="none"`` never paced). ``on_resync`` is called
    each time the pace starts over because the loop fell :data:`RESYNC_BEHIND_S` behind it.
    """

    def __init__(
        self, speed: float | None, pacing: Pacing, log: Callable[[str], None], on_resync: Callable[[], None]
    ) -> None:
        self.speed = speed
        self.pacing = pacing
        self.log = log
        self._on_resync = on_resync
        self.anchor: tuple[float, int] | None = None  # (wall, sim_us) where the pace started
        self.anchor_speed: float | None = None  # the speed the pace of anchor is kept at
        self.stall_until = 0.0  # wall time until which the rig holds still
        self.fallback: Fallback | None = None  # why the loop runs at real time
        self.host_spoke = False  # the client has sent a byte since it connected
        self.host_rx_us = 0  # simulated time of the client's latest bytes
        self._warned = -math.inf

    @property
    def at_speed(self) -> bool:
        """Paced at the rig's own speed (a paced rig's step runs in parts)."""
        return self.speed is not None and self.anchor is not None

    @property
    def unpaced(self) -> bool:
        """The loop runs flat out (no speed, and a client or ``pacing="none"``): it batches."""
        return self.speed is None and self.anchor is None

    def restart(self) -> None:
        """The pace starts over at the next step (a client came or went, a loop starts)."""
        self.anchor = None

    def host_sent(self, sim_us: int) -> None:
        """The client sent bytes at simulated time ``sim_us``."""
        self.host_spoke = True
        self.host_rx_us = sim_us

    def client_connected(self, settle_s: float) -> None:
        """A new client: it has said nothing yet, and the rig holds still for ``settle_s``."""
        self.host_spoke = False
        self.anchor = None
        self.stall_until = max(self.stall_until, time.monotonic() + settle_s)

    def stall(self, wall_s: float) -> None:
        """The rig holds still for ``wall_s`` of wall time from now."""
        self.stall_until = time.monotonic() + wall_s

    def wait_s(self, now: float, sim_us: int, serial: SerialServer) -> float:
        """How long to wait before the step at ``sim_us`` (0: step now)."""
        if now < self.stall_until:
            self.anchor = None
            return self.stall_until - now
        connected = serial.connected
        if connected and serial.backlogged:
            serial.flush()  # offered again: what tells a slow client from a hung one
        hung = connected and serial.hung
        if connected and serial.backlogged and not hung:
            self.anchor = None
            return IDLE_WAIT_S
        speed = self.speed
        self.fallback = None
        if hung:  # a client that reads nothing: the bench's board runs on, in real time
            speed = 1.0
            self.fallback = "hung"
        elif speed is None:
            silent = connected and self.host_spoke and sim_us - self.host_rx_us > HOST_LEAD_US
            if self.pacing == "none" or (connected and not silent):
                self.anchor = None
                return 0.0
            self.fallback = "silent" if connected else None
            # auto, no client, or a client silent for HOST_LEAD_US: a board on the bench runs on
            # in real time, and its watchdog times the host's silence by the wall clock
            speed = 1.0
        anchor = self.anchor
        if anchor is None or self.anchor_speed != speed:
            self.anchor = anchor = (now, sim_us)
            self.anchor_speed = speed
        due = anchor[0] + (sim_us - anchor[1]) / (1e6 * speed)
        if now - due > RESYNC_BEHIND_S:
            self._resync(anchor, now, sim_us, speed)
            return 0.0
        return due - now if due > now else 0.0

    def sleep_until_due(self, sim_us: int) -> None:
        """Within a paced step: wait until simulated time ``sim_us`` is due on the wall clock."""
        anchor, speed = self.anchor, self.anchor_speed
        if anchor is None or speed is None:
            return
        wait = anchor[0] + (sim_us - anchor[1]) / (1e6 * speed) - time.monotonic()
        if 0.0 < wait < RESYNC_BEHIND_S:
            time.sleep(wait)

    def _resync(self, anchor: tuple[float, int], now: float, sim_us: int, speed: float) -> None:
        """The loop is too far behind its pace: the pace starts over from now."""
        wall0, sim0 = anchor
        self.anchor = (now, sim_us)
        self._on_resync()
        if now - self._warned >= PACE_WARNING_EVERY_S:
            self._warned = now
            running = (sim_us - sim0) / 1e6 / (now - wall0)
            self.log(f"virtual rig: cannot keep {speed:g}x real time (running {running:.1f}x)")
