"""When the virtual rig's faults and commands take effect: asked from any thread, run by the
loop's thread at the next step or at a given simulated time (``VirtualRig.nack`` and the like).
"""

from __future__ import annotations

import heapq
import itertools
import math
import queue
from collections.abc import Callable

from pneumarc.errors import PneumaError


def seconds_to_us(at_s: float | None, now_us: int) -> int:
    """Simulated time ``at_s`` in microseconds; None: ``now_us``. A bad time is a PneumaError."""
    if at_s is None:
        return now_us
    if not (at_s >= 0 and math.isfinite(at_s)):
        raise PneumaError(f"a fault time must be a non-negative number of simulated seconds, got {at_s}")
    return int(round(at_s * 1e6))


class Schedule:
    """Commands from any thread, and the actions due at a simulated time.

    ``now_us`` gives the rig's simulated time when the loop's thread takes a command in.
    """

    def __init__(self, now_us: Callable[[], int]) -> None:
        self._now_us = now_us
        self._commands: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._events: list[tuple[int, int, Callable[[], None]]] = []
        self._event_seq = itertools.count()

    def command(self, action: Callable[[], None]) -> None:
        """``action`` runs in the loop's thread before the next step (any thread may call this)."""
        self._commands.put(action)

    def at(self, at_s: float | None, action: Callable[[], None]) -> None:
        """``action`` runs at the start of the step at simulated time ``at_s`` (None: the next
        step; a time already past: the next step too). Any thread may call this."""

        def schedule() -> None:
            heapq.heappush(self._events, (seconds_to_us(at_s, self._now_us()), next(self._event_seq), action))

        if at_s is not None:
            seconds_to_us(at_s, 0)  # reject a bad time in the caller's thread
        self._commands.put(schedule)

    def drain_commands(self) -> None:
        """Runs the commands asked for so far (in the loop's thread)."""
        commands = self._commands
        while not commands.empty():  # this thread is the only reader: not empty, so get() has one
            commands.get_nowait()()

    def due(self, t_us: int) -> bool:
        """An action is due at simulated time ``t_us``."""
        return bool(self._events) and self._events[0][0] <= t_us

    def run_due(self, t_us: int) -> None:
        """Runs the actions due at ``t_us``, in order of time, then of asking."""
        events = self._events
        while events and events[0][0] <= t_us:
            heapq.heappop(events)[2]()
