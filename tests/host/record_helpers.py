"""A virtual rig in this process (its truth at hand) and ``host record`` in another, as a user runs it.

The rig runs in a background thread and keeps every :class:`StepRecord` with the wall time it
was made, so a test can compare what the recorder wrote with what the board and the twin did.
``host record`` runs as a subprocess (``python -m pneumarc.cli record ...``) so that it shares
no interpreter, GIL or clock hooks with the rig.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from pneumarc.sim.natnet_server import free_udp_port
from pneumarc.sim.rig import MocapOptions, StepRecord, VirtualRig
from pneumarc.sim.spawn import package_env


@dataclass
class RigRun:
    rig: VirtualRig
    records: list[tuple[float, StepRecord]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def port(self) -> str:
        return self.rig.serial_url

    @property
    def mocap(self) -> str | None:
        return self.rig.mocap_url

    def steps(self) -> list[tuple[float, StepRecord]]:
        with self.lock:
            return list(self.records)


@contextmanager
def running_rig(
    backend: str = "native",
    *,
    topology: str = "sealed",
    p0_psi: float = 1.0,
    seed: int = 3,
    pacing: str = "auto",
    speed: float | None = 1.0,
    mocap: bool = True,
    latency_ms: float = 0.0,
    rate_hz: int = 100,
    **kwargs,
) -> Iterator[RigRun]:
    records: list[tuple[float, StepRecord]] = []
    lock = threading.Lock()

    def keep(record: StepRecord) -> None:
        with lock:
            records.append((time.monotonic(), record))

    options = (
        MocapOptions(data_port=free_udp_port(), command_port=0, latency_ms=latency_ms, rate_hz=rate_hz)
        if mocap
        else None
    )
    rig = VirtualRig(
        backend,
        topology,
        p0_psi,
        seed=seed,
        pacing=pacing,
        speed=speed,
        mocap=options,
        on_step=keep,
        log=lambda _line: None,
        **kwargs,
    )
    run = RigRun(rig, records, lock)
    rig.start()
    try:
        yield run
    finally:
        rig.close()


def host_record(out: Path, port: str, *args: str) -> subprocess.Popen:
    """``host record`` in a subprocess (this checkout's package), without a progress bar."""
    return subprocess.Popen(
        [sys.executable, "-m", "pneumarc.cli", "record", "--port", port, "--out", str(out), "--no-progress", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=package_env(),
    )
