#!/usr/bin/env python3
"""Soak: N consecutive ``host record`` trials of D seconds against one unpaced ``host sim``.

    python3 tools/soak_record.py                      # 50 x 60 s, the README's virtual-rig session
    python3 tools/soak_record.py --runs 3 --duration 10 --load 2

Each trial is the command a user runs (``python -m pneumarc.cli record``, this package), against
``host sim`` with its default pacing (as fast as the host reads); ``--load K`` runs K busy
processes beside them, as a loaded PC (or the test suite) would. Prints one line per trial (exit
code, wall time, the recorder's longest keep-alive gap and main-loop iteration, the reason it
stopped) and how many completed; exits 1 unless all did. tests/host/test_soak_record.py runs
a fixed slice of it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "host"))

from pneumarc.errors import PneumaError  # noqa: E402
from pneumarc.sim.spawn import host_sim, package_env  # noqa: E402

BUSY = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end:\n    sum(i * i for i in range(5000))\n"


@dataclass
class Run:
    """One trial of the soak: how it ended and what the recorder measured."""

    index: int
    exit_code: int
    wall_s: float
    reason: str
    keep_alive: dict = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return self.exit_code == 0

    def line(self) -> str:
        k = self.keep_alive
        gap, loop = k.get("thread_longest_gap_s", float("nan")), k.get("main_loop_longest_s", float("nan"))
        return (
            f"run {self.index:3d}: exit {self.exit_code}, {self.wall_s:6.1f} s wall, keep-alive gap {gap:.3f} s, "
            f"main loop {loop:.3f} s{'' if self.complete else ': ' + self.reason}"
        )


def _host(*args: str) -> list[str]:
    return [sys.executable, "-m", "pneumarc.cli", *args]


def soak(
    runs: int = 50,
    duration_s: float = 60.0,
    load: int = 0,
    folder: Path | None = None,
    sim_args: tuple[str, ...] = (),
    log=print,
) -> list[Run]:
    """Runs the soak (module docstring); returns one :class:`Run` per trial."""
    burners = [
        subprocess.Popen([sys.executable, "-c", BUSY.format(s=runs * (duration_s + 30) + 60)]) for _ in range(load)
    ]
    out: list[Run] = []
    try:
        with host_sim(*sim_args) as sim, tempfile.TemporaryDirectory(prefix="soak_record_") as tmp:
            where = Path(folder) if folder is not None else Path(tmp)
            where.mkdir(parents=True, exist_ok=True)
            for i in range(runs):
                name = where / f"run_{i:03d}"
                started = time.monotonic()
                proc = subprocess.run(
                    _host(
                        "record",
                        "--port",
                        sim.serial_url,
                        "--mocap",
                        sim.mocap_url,
                        "--duration",
                        f"{duration_s:g}",
                        "--out",
                        str(name),
                        "--overwrite",
                        "--no-progress",
                    ),
                    capture_output=True,
                    text=True,
                    env=package_env(),
                )
                meta_path = name.with_suffix(".json")
                meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
                reason = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else meta.get("stop_reason", "")
                run = Run(i, proc.returncode, time.monotonic() - started, reason, meta.get("keep_alive") or {})
                out.append(run)
                log(run.line())
    finally:
        for b in burners:
            b.kill()
            b.wait()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=50, help="trials in a row (default 50)")
    p.add_argument("--duration", type=float, default=60.0, metavar="S", help="each trial's length (default 60 s)")
    p.add_argument("--load", type=int, default=0, metavar="K", help="busy processes beside them (default 0)")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the trials in DIR")
    args = p.parse_args(argv)
    started = time.monotonic()
    try:
        runs = soak(args.runs, args.duration, args.load, args.keep)
    except PneumaError as e:
        print(f"soak_record: {e}", file=sys.stderr)
        return 2
    done = sum(r.complete for r in runs)
    worst = max((r.keep_alive.get("thread_longest_gap_s", 0.0) for r in runs), default=0.0)
    print(
        f"{done} of {len(runs)} recordings of {args.duration:g} s completed (load {args.load}); longest keep-alive "
        f"gap {worst:.3f} s; {time.monotonic() - started:.0f} s wall"
    )
    return 0 if done == len(runs) else 1


if __name__ == "__main__":
    sys.exit(main())
