#!/usr/bin/env python3
"""Signal diversity of the recorded pouch pressures on the virtual rig, beside the paper's.

    python3 tools/check_twin_diversity.py [--seconds 200] [--discard 10] [--seed 1]
                                          [--backend native|avr] [--jobs 2] [--json]

For each topology (coupled, sealed) runs one circular trial (P0 = 1 psi, p_max = 10 psi,
T = 10 s) on the virtual rig, as a host would: connects to its serial port, waits for the info
frame, sends start_waveform for the trial's duration and pings every 0.2 s of device time.
From the firmware's telemetry it takes the five pouches' ADC counts, converts them to psi with
shared/calibration.md's nominal chain, drops the first and last ``--discard`` seconds of the
trial and computes the paper's mean inter-pouch correlation r_bar and PC1 variance share
(``pneumarc.diversity``). The paper's numbers (its summary table and Results: coupled r_bar 0.992 +/-
0.005 and PC1 about 99 %, sealed r_bar 0.931 +/- 0.055, over its 18 trials per topology) are
printed beside them; nothing is tuned to match.

The topologies run in parallel, one CPU each (``--jobs``). Exit status: 0 when every trial
ran cleanly, whatever the numbers; 1 when a trial failed (a rig that cannot start, link
errors, missing telemetry, a host timeout, ADC faults, a refused command); 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "host"))

import numpy as np  # noqa: E402

from pneumarc import wire  # noqa: E402
from pneumarc.study.metrics import mean_pairwise_correlation, pc1_variance_share  # noqa: E402
from pneumarc.errors import PneumaError  # noqa: E402

PROG = "check_twin_diversity"
TOPOLOGIES = ("coupled", "sealed")
P0_PSI = 1.0
PMAX_MPSI = 10_000
PERIOD_MS = 10_000  # T = 10 s, f = 0.1 Hz (paper, Eq. 4)
TICK_US = 10_000  # one telemetry frame per 10 ms tick
PING_EVERY_US = 200_000  # device time between pings; the firmware's watchdog trips after 1 s
SILENCE_LIMIT_S = 30.0  # wall time without a frame after which the link is taken as dead
# A trial slower than real time has gone wrong (native runs ~8x real time here, avr ~3x):
# give up after this much wall time per device second, plus a minute for building and boot.
WALL_S_PER_TRIAL_S = 1.0
WALL_S_EXTRA = 60.0
N_POUCHES = 5

# shared/calibration.md section 2, nominal: psi = gain * (counts - offset).
ADC_OFFSET_COUNTS = 8000.0 / 3.0  # 0.5 V / 187.5 uV = 2666.67 counts at 0 psi
ADC_GAIN_PSI_PER_COUNT = 1.40625e-3  # 187.5 uV * 30 psi / 4 V

# The paper's values (its summary table; Results and Discussion for PC1, from its representative
# coupled trial). None: not reported.
PAPER: dict[str, dict[str, float | None]] = {
    "coupled": {"r_bar": 0.992, "r_bar_sd": 0.005, "pc1_percent": 99.0},
    "sealed": {"r_bar": 0.931, "r_bar_sd": 0.055, "pc1_percent": None},
}

STATUS = wire.FLAGS["status"]
WAVEFORM_ACTIVE = int(STATUS.waveform_active)
HOST_TIMEOUT = int(STATUS.host_timeout)


class WaitingBytes:
    """A pyserial port whose ``read(n)`` waits (up to the port's timeout) for one byte, then
    returns it with whatever else is already waiting, up to n bytes, without waiting again.

    :class:`pneumarc.link.FrameStream` reads ``in_waiting`` bytes at a time, and pyserial's
    ``socket://`` port reports ``in_waiting`` as 1 whenever anything is there, which makes
    one read per byte; the virtual rig streams ~3.6 kB of telemetry per simulated second.
    """

    def __init__(self, port: Any) -> None:
        self.port = port

    def read(self, n: int, /) -> bytes:
        head = self.port.read(1)
        if not head or n <= 1:
            return head
        timeout, self.port.timeout = self.port.timeout, 0
        try:
            return head + self.port.read(n - 1)
        finally:
            self.port.timeout = timeout

    def write(self, data: bytes, /) -> int | None:
        return self.port.write(data)

    def close(self) -> None:
        self.port.close()


class TrialError(PneumaError):
    """The trial itself failed: the numbers it would give are not to be trusted."""


def counts_to_psi(counts: np.ndarray | Sequence[int]) -> np.ndarray:
    """ADS1115 counts (PGA +/-6.144 V) of a 0.5-4.5 V, 0-30 psi transducer as psi gauge,
    with shared/calibration.md's nominal offset and gain (no per-sensor fit on the twin)."""
    return ADC_GAIN_PSI_PER_COUNT * (np.asarray(counts, dtype=float) - ADC_OFFSET_COUNTS)


@dataclass(frozen=True)
class Tick:
    """What the analysis needs of one telemetry frame."""

    time_us: int  # device time, unwrapped (no 2^32 wrap)
    status: int
    faults: int
    adc_counts: tuple[int, ...]


@dataclass
class TrialResult:
    """One topology's trial: the metrics (None when it failed) and how it went."""

    topology: str
    ok: bool
    error: str | None = None
    frames: int = 0  # telemetry frames in the analysis window
    r_bar: float | None = None
    pc1_percent: float | None = None  # covariance of the pouch pressures (psi^2)
    pc1_percent_zscored: float | None = None  # correlation matrix (z-scored pressures)
    wall_s: float = 0.0
    link: dict[str, int] = field(default_factory=dict)


def window(ticks: Sequence[Tick], seconds: float, discard_s: float) -> np.ndarray:
    """The ADC counts (n, 5) of the trial's ticks from ``discard_s`` after its start to
    ``discard_s`` before its end; the trial starts at the first tick with the waveform active.

    Raises TrialError when a tick of the window is missing, repeated, or has the waveform
    inactive, a host timeout or any fault bit (a stale pouch repeats an old reading)."""
    start = next((t.time_us for t in ticks if t.status & WAVEFORM_ACTIVE), None)
    if start is None:
        raise TrialError(f"no telemetry with the waveform active among {len(ticks)} frames")
    lo = start + round(discard_s * 1e6)
    hi = start + round((seconds - discard_s) * 1e6)
    expected = (hi - lo + TICK_US - 1) // TICK_US
    kept = [t for t in ticks if lo <= t.time_us < hi]
    if len(kept) != expected:
        raise TrialError(f"expected {expected} telemetry frames (one per 10 ms) from {discard_s:g} s to "
                         f"{seconds - discard_s:g} s of the trial, got {len(kept)}")
    times = np.array([t.time_us for t in kept], dtype=np.int64)
    if np.any(np.diff(times) != TICK_US):
        i = int(np.argmax(np.diff(times) != TICK_US))
        raise TrialError(f"telemetry not one frame per {TICK_US} us: {times[i + 1] - times[i]} us between "
                         f"frames at {(times[i] - start) / 1e6:.2f} s of the trial")
    for t in kept:
        problem = ("host timeout" if t.status & HOST_TIMEOUT else "waveform inactive"
                   if not t.status & WAVEFORM_ACTIVE else f"faults 0x{t.faults:04X}" if t.faults else None)
        if problem:
            raise TrialError(f"{problem} at {(t.time_us - start) / 1e6:.2f} s of the trial")
    counts = np.array([t.adc_counts for t in kept], dtype=float)
    if counts.shape[1:] != (N_POUCHES,):
        raise TrialError(f"expected {N_POUCHES} pouch counts per frame, got shape {counts.shape}")
    return counts


def record_trial(backend: str, topology: str, seconds: float, seed: int) -> tuple[list[Tick], dict[str, int]]:
    """Runs one circular trial on a fresh virtual rig and returns its telemetry and the link's
    counters. Raises TrialError for a trial that went wrong, PneumaError for a rig that
    cannot start."""
    from pneumarc.link import Link, open_port
    from pneumarc.sim.rig import VirtualRig

    log: list[str] = []
    rig = VirtualRig(backend, topology, P0_PSI, seed=seed, mocap=None, log=log.append)
    ticks: list[Tick] = []
    device_stats: dict[str, int] = {}
    try:
        rig.start()
        with Link(WaitingBytes(open_port(rig.serial_url, timeout=0.5))) as link:
            link.frames.read_size = 4096
            started = last_frame = time.monotonic()
            give_up_s = WALL_S_EXTRA + WALL_S_PER_TRIAL_S * seconds
            start_us: int | None = None  # device time of the trial's first tick

            def next_frame() -> wire.Frame:
                nonlocal last_frame
                while True:
                    frame = link.frames.read_frame()
                    now = time.monotonic()
                    if now - started > give_up_s:
                        done = (ticks[-1].time_us - start_us) / 1e6 if ticks and start_us is not None else 0.0
                        raise TrialError(f"gave up after {give_up_s:.0f} s of wall time with {done:.1f} s of the "
                                         f"{seconds:g} s trial done (slower than real time)")
                    if frame is not None:
                        last_frame = now
                        return frame
                    if not rig.running:
                        raise TrialError("the virtual rig stopped: " + (log[-1] if log else "no log line"))
                    if now - last_frame > SILENCE_LIMIT_S:
                        raise TrialError(f"no frame for {SILENCE_LIMIT_S:g} s of wall time")

            while next_frame().type != "info":
                pass
            sent = link.commands.send("start_waveform", waveform="circular", pmax_mpsi=PMAX_MPSI,
                                      duration_ms=round(seconds * 1000), period_ms=PERIOD_MS)
            pinged_us = 0
            wraps, last_raw = 0, None
            while start_us is None or ticks[-1].time_us < start_us + seconds * 1e6:
                frame = next_frame()
                if frame.type == "error" and frame.fields["cmd_seq"] == sent.seq:
                    raise TrialError(f"start_waveform refused: {frame.fields}")
                if frame.type == "stats":
                    device_stats = dict(frame.fields)
                if frame.type != "telemetry":
                    continue
                if last_raw is not None and frame.time_us < last_raw:
                    wraps += 1
                last_raw = frame.time_us
                tick = Tick(frame.time_us + wraps * wire.TIME_MODULUS, frame.fields["status"],
                            frame.fields["faults"], tuple(frame.fields["adc_counts"]))
                ticks.append(tick)
                if start_us is None and tick.status & WAVEFORM_ACTIVE:
                    start_us = tick.time_us
                if tick.time_us - pinged_us >= PING_EVERY_US:
                    link.commands.send("ping")
                    pinged_us = tick.time_us
            link.commands.send("stop")
            s = link.frames.stats
            counters = {"frames": s.frames, "bad_frames": s.error_count, "seq_gaps": s.seq_gaps,
                        "duplicates": s.duplicates, "reboots": s.reboots,
                        "device_tx_dropped": int(device_stats.get("tx_dropped", 0)),
                        "device_host_timeouts": int(device_stats.get("host_timeouts", 0))}
    finally:
        rig.close()
    if counters["bad_frames"] or counters["seq_gaps"] or counters["reboots"]:
        raise TrialError(f"link errors: {counters['bad_frames']} bad frames, {counters['seq_gaps']} frames "
                         f"missing by seq, {counters['reboots']} reboots")
    return ticks, counters


def run_topology(backend: str, topology: str, seconds: float, discard_s: float, seed: int,
                 cpu: int | None = None) -> TrialResult:
    """One topology's trial and its metrics; a failed trial comes back with ``ok=False``.
    ``cpu``: keep this process (and the board it starts) on that CPU."""
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except (AttributeError, OSError):
            pass
    t0 = time.monotonic()
    result = TrialResult(topology, ok=False)
    try:
        ticks, result.link = record_trial(backend, topology, seconds, seed)
        psi = counts_to_psi(window(ticks, seconds, discard_s))
        result.frames = len(psi)
        result.r_bar = mean_pairwise_correlation(psi)
        result.pc1_percent = 100.0 * pc1_variance_share(psi)
        result.pc1_percent_zscored = 100.0 * pc1_variance_share(psi, standardize=True)
        result.ok = True
    except TrialError as e:
        result.error = str(e)
    except PneumaError as e:  # the rig or the metrics: report, do not crash the other trial
        result.error = f"{type(e).__name__}: {e}"
    result.wall_s = time.monotonic() - t0
    return result


def run_all(backend: str, seconds: float, discard_s: float, seed: int, jobs: int) -> list[TrialResult]:
    """Both topologies, in ``jobs`` processes at once (each held to its own CPU)."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = list(range(os.cpu_count() or 1))
    jobs = max(1, min(jobs, len(TOPOLOGIES), len(cpus)))
    if jobs == 1:
        return [run_topology(backend, t, seconds, discard_s, seed) for t in TOPOLOGIES]
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        futures = [pool.submit(run_topology, backend, t, seconds, discard_s, seed, cpus[-1 - i % len(cpus)])
                   for i, t in enumerate(TOPOLOGIES)]
        return [f.result() for f in futures]


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, spec)


def table(results: Sequence[TrialResult]) -> list[str]:
    """The aligned table of the measured and the paper's values."""
    head = ("topology", "r_bar", "paper_r_bar", "PC1_%", "paper_PC1_%", "frames")
    rows = [head]
    for r in results:
        paper = PAPER[r.topology]
        paper_r = f"{paper['r_bar']:.3f} ± {paper['r_bar_sd']:.3f}"
        paper_pc1 = f"~{paper['pc1_percent']:.0f}" if paper["pc1_percent"] is not None else "-"
        rows.append((r.topology, _fmt(r.r_bar, ".4f"), paper_r, _fmt(r.pc1_percent, ".2f"), paper_pc1,
                     str(r.frames) if r.ok else "failed"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    return ["  ".join(cell.ljust(w) if i == 0 else cell.rjust(w) for i, (cell, w) in enumerate(zip(row, widths,
                                                                                                    strict=True)))
            for row in rows]


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="The numbers come from the lab's calibrated twin of the arm (the virtual rig), "
                                "not from the lab's arm.")
    p.add_argument("--seconds", type=float, default=200.0, help="trial length in device seconds (default: 200)")
    p.add_argument("--discard", type=float, default=10.0, metavar="SECONDS",
                   help="seconds dropped at the start and at the end (default: 10)")
    p.add_argument("--seed", type=int, default=1,
                   help="seed of the twin's sensor noise (default: 1); the tick at which the waveform starts "
                   "depends on the host's timing, so repeated runs can differ in the last digits")
    p.add_argument("--backend", choices=("native", "avr"), default="native",
                   help="native: the firmware core built for the PC; avr: the Mega image under simavr")
    p.add_argument("--jobs", type=int, default=2, help="trials at once, one CPU each (default: 2)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = p.parse_args(argv)
    if not (math.isfinite(args.seconds) and math.isfinite(args.discard) and args.discard >= 0):
        p.error(f"--seconds and --discard must be finite and --discard >= 0, got {args.seconds:g}, {args.discard:g}")
    if args.seconds - 2 * args.discard < 1.0:
        p.error(f"--seconds {args.seconds:g} leaves {args.seconds - 2 * args.discard:g} s after discarding "
                f"{args.discard:g} s at each end; at least 1 s must remain")
    if args.jobs < 1:
        p.error(f"--jobs must be at least 1, got {args.jobs}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    t0 = time.monotonic()
    results = run_all(args.backend, args.seconds, args.discard, args.seed, args.jobs)
    wall = time.monotonic() - t0
    source = "the lab's calibrated twin of the arm on the virtual rig, not the lab's arm"
    if args.json:
        print(json.dumps({
            "trial": {"waveform": "circular", "p0_psi": P0_PSI, "pmax_psi": PMAX_MPSI / 1000,
                      "period_s": PERIOD_MS / 1000, "seconds": args.seconds, "discard_s": args.discard,
                      "backend": args.backend, "seed": args.seed},
            "pc1_definition": "largest eigenvalue / trace of the covariance of the pouch pressures (psi); "
                              "pc1_percent_zscored: of their correlation matrix",
            "results": [asdict(r) | {"paper": PAPER[r.topology]} for r in results],
            "wall_s": round(wall, 2),
            "source": source,
        }, indent=2))
    else:
        print(f"circular trial, P0 = {P0_PSI:g} psi, p_max = {PMAX_MPSI / 1000:g} psi, {args.seconds:g} s "
              f"(first and last {args.discard:g} s discarded), {args.backend} board, seed {args.seed}")
        print("\n".join(table(results)))
        print("PC1_%: largest eigenvalue of the pouch pressures' covariance over its trace (--json: also z-scored).")
        print("paper: mean +/- SD over its 18 trials per topology; PC1 from its representative coupled trial.")
        print(f"These numbers come from {source}.")
        print(f"wall time {wall:.1f} s")
    failed = [r for r in results if not r.ok]
    for r in failed:
        print(f"{PROG}: {r.topology} trial failed: {r.error}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
