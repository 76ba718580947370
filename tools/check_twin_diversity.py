#!/usr/bin/env python3
"""Signal diversity of the recorded pouch pressures on the virtual rig, beside the paper's: a benchmark.

    python3 tools/check_twin_diversity.py [--seconds 200] [--discard 10] [--seed 1] [--backend native|avr]
                                          [--jobs 2] [--keep DIR] [--json]

For each topology (coupled, sealed) one circular trial (P0 = 1 psi, p_max = 10 psi, T = 10 s),
recorded as ``host record`` records it from ``host sim`` (:func:`pneumarc.sim.spawn.host_sim`,
:func:`pneumarc.record.session.record_trial`; no mocap, which r_bar and PC1 do not need, so the rig
runs as fast as the recorder reads; the counts turned into psi by :mod:`pneumarc.calibration`).
On the rows between the margins (the first and last ``--discard`` seconds dropped, as ``host study``
drops them: :func:`pneumarc.study.per_trial.rows_between_margins`) it computes the paper's mean
inter-pouch correlation r_bar and PC1 variance share (:mod:`pneumarc.study.metrics`) and prints them
beside the paper's (:mod:`pneumarc.study.published`: coupled r_bar 0.992 +/- 0.005 and PC1 about
99 %, sealed r_bar 0.931 +/- 0.055, over its 18 trials per topology). Nothing is tuned to match;
nothing is asserted on the numbers.

Exit status: 0 when every trial ran cleanly, whatever the numbers; 1 when a trial failed (a rig
that cannot start, an incomplete trial, frames lost, a host timeout or ADC faults in the window);
2 for bad arguments.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import multiprocessing
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "host"))

import numpy as np  # noqa: E402

from pneumarc import wire  # noqa: E402
from pneumarc.calibration import Calibration  # noqa: E402
from pneumarc.errors import PneumaError  # noqa: E402
from pneumarc.record.session import TrialSpec, record_trial  # noqa: E402
from pneumarc.sim.spawn import host_sim  # noqa: E402
from pneumarc.study import published as PUB  # noqa: E402
from pneumarc.study.campaign import trial_name  # noqa: E402
from pneumarc.study.metrics import mean_pairwise_correlation, pc1_variance_share  # noqa: E402
from pneumarc.study.per_trial import rows_between_margins  # noqa: E402
from pneumarc.trial import Trial, integrity_problem, read_trial  # noqa: E402

PROG = "check_twin_diversity"
TOPOLOGIES = ("coupled", "sealed")
P0_PSI = 1.0
PMAX_PSI = 10.0
PERIOD_S = 10.0  # T = 10 s, f = 0.1 Hz (paper, Eq. 4)
WAVEFORM = "circular"
HOST_TIMEOUT = int(wire.Status.host_timeout)
WAVEFORM_ACTIVE = int(wire.Status.waveform_active)
# The recorder keeps a few idle rows before the waveform starts and 0.5 s after it ends, and the
# margins count from the first and last rows: a shorter discard would reach into them.
MIN_DISCARD_S = 1.0


def paper(topology: str) -> dict[str, float | None]:
    """The paper's r_bar (Table 2, mean and SD over its 18 trials) and PC1 % (its representative
    coupled trial, Fig. 3c; none printed for sealed) of ``topology``."""
    r = PUB.TABLE2["r_bar"][topology]
    pc1 = PUB.TOPOLOGY["pc1_percent_representative_coupled"].value if topology == "coupled" else None
    return {"r_bar": r.value, "r_bar_sd": r.sd, "pc1_percent": pc1}


class TrialError(PneumaError):
    """The trial itself failed: the numbers it would give are not to be trusted."""


@dataclass
class TrialResult:
    """One topology's trial: the metrics (None when it failed) and how it went."""

    topology: str
    ok: bool
    error: str | None = None
    frames: int = 0  # telemetry rows in the analysis window
    r_bar: float | None = None
    pc1_percent: float | None = None  # covariance of the pouch pressures (psi^2)
    pc1_percent_zscored: float | None = None  # correlation matrix (z-scored pressures)
    wall_s: float = 0.0
    calibration: str | None = None  # what turned the counts into psi (the trial's metadata)
    link: dict[str, Any] = field(default_factory=dict)


def window(trial: Trial, discard_s: float) -> np.ndarray:
    """The row numbers of ``trial`` between its margins of ``discard_s`` seconds, checked.

    Raises TrialError when a row of the window is missing (the device clock jumps by more than a
    tick) or repeated, or has the waveform inactive, a host timeout or any fault bit (a stale pouch
    repeats an old reading)."""
    rows = rows_between_margins(trial, discard_s)
    tick_us = 1e6 / float((trial.meta.get("firmware") or {}).get("tick_hz") or 100)
    t_s = trial.ticks["t_s"]
    steps = np.diff(trial.ticks["device_time_us"][rows])
    if len(steps) and not np.all(np.abs(steps - tick_us) < 0.5):
        i = int(np.argmax(np.abs(steps - tick_us) >= 0.5))
        raise TrialError(
            f"telemetry not one frame per {tick_us:g} us: {steps[i]:.0f} us between the rows at "
            f"{t_s[rows[i]]:.2f} s and {t_s[rows[i + 1]]:.2f} s of the trial"
        )
    status = trial.ticks["status"][rows].astype(np.int64)
    faults = trial.ticks["faults"][rows].astype(np.int64)
    for k in range(len(rows)):
        problem = (
            "host timeout"
            if status[k] & HOST_TIMEOUT
            else "waveform inactive"
            if not status[k] & WAVEFORM_ACTIVE
            else f"faults 0x{faults[k]:04X}"
            if faults[k]
            else None
        )
        if problem:
            raise TrialError(f"{problem} at {t_s[rows[k]]:.2f} s of the trial")
    return rows


def analyse(trial: Trial, discard_s: float) -> TrialResult:
    """r_bar and PC1 of one recorded trial over its window (:func:`window`)."""
    topology = str((trial.meta.get("trial") or {}).get("topology"))
    problem = integrity_problem(trial)
    if problem:
        raise TrialError(problem)
    rows = window(trial, discard_s)
    psi = trial.pressures_psi()[rows]
    cal = Calibration.from_dict(trial.meta["calibration"])
    return TrialResult(
        topology,
        ok=True,
        frames=len(rows),
        r_bar=mean_pairwise_correlation(psi),
        pc1_percent=100.0 * pc1_variance_share(psi),
        pc1_percent_zscored=100.0 * pc1_variance_share(psi, standardize=True),
        calibration=cal.source,
    )


def run_topology(folder: Path, backend: str, topology: str, seconds: float, discard_s: float, seed: int) -> TrialResult:
    """Records one topology's trial into ``folder`` (replacing one of the same name) and analyses it;
    a failed trial comes back with ``ok=False``."""
    name = trial_name(topology, P0_PSI, WAVEFORM, PMAX_PSI)
    spec = TrialSpec(
        waveform=WAVEFORM, pmax_psi=PMAX_PSI, duration_s=seconds, topology=topology, p0_psi=P0_PSI, period_s=PERIOD_S
    )
    t0 = time.monotonic()
    link: dict[str, Any] = {}
    try:
        with host_sim(
            backend=backend, topology=topology, p0_psi=P0_PSI, seed=seed, log=folder / f"{name}.sim.log"
        ) as sim:
            recorded = record_trial(sim.serial_url, folder / name, spec, overwrite=True)
        c = recorded.counts
        link = {
            k: c.get(k)
            for k in ("rows", "seq_gaps", "duplicates", "link_lost", "overruns", "tx_dropped", "host_timeouts")
        }
        link["link_errors"] = sum((c.get("link_errors") or {}).values())
        if not recorded.complete:
            raise TrialError(f"incomplete: {recorded.stop_reason}")
        if link["seq_gaps"] or link["link_errors"] or link["link_lost"]:
            raise TrialError(
                f"link errors: {link['seq_gaps']} frames missing by seq, {link['link_errors']} bad "
                f"frames, the link lost {link['link_lost']} time(s)"
            )
        result = analyse(read_trial(folder / name), discard_s)
    except TrialError as e:
        result = TrialResult(topology, ok=False, error=str(e))
    except PneumaError as e:  # the rig or the metrics: report, do not hide the other trial
        result = TrialResult(topology, ok=False, error=f"{type(e).__name__}: {e}")
    result.link = link
    result.wall_s = time.monotonic() - t0
    return result


def run_all(folder: Path, backend: str, seconds: float, discard_s: float, seed: int, jobs: int) -> list[TrialResult]:
    """Both topologies into ``folder``, ``jobs`` at once (each in a process of its own, its rig in another)."""
    jobs = max(1, min(jobs, len(TOPOLOGIES)))
    if jobs == 1:
        return [run_topology(folder, backend, t, seconds, discard_s, seed) for t in TOPOLOGIES]
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        futures = [pool.submit(run_topology, folder, backend, t, seconds, discard_s, seed) for t in TOPOLOGIES]
        return [f.result() for f in futures]


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, spec)


def table(results: Sequence[TrialResult]) -> list[str]:
    """The aligned table of the measured and the paper's values."""
    head = ("topology", "r_bar", "paper_r_bar", "PC1_%", "paper_PC1_%", "frames")
    rows = [head]
    for r in results:
        p = paper(r.topology)
        paper_r = f"{p['r_bar']:.3f} ± {p['r_bar_sd']:.3f}"
        paper_pc1 = f"~{p['pc1_percent']:.0f}" if p["pc1_percent"] is not None else "-"
        rows.append(
            (
                r.topology,
                _fmt(r.r_bar, ".4f"),
                paper_r,
                _fmt(r.pc1_percent, ".2f"),
                paper_pc1,
                str(r.frames) if r.ok else "failed",
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    return [
        "  ".join(
            cell.ljust(w) if i == 0 else cell.rjust(w) for i, (cell, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in rows
    ]


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog=PROG,
        description=(__doc__ or "").splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="The numbers come from the lab's calibrated twin of the arm (the virtual rig), not from the lab's arm.",
    )
    p.add_argument("--seconds", type=float, default=200.0, help="trial length in device seconds (default: 200)")
    p.add_argument(
        "--discard",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help=f"seconds dropped at the start and at the end, at least {MIN_DISCARD_S:g} (default: 10)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=1,
        help="seed of the twin's sensor noise (default: 1); the tick at which the waveform starts "
        "depends on the host's timing, so repeated runs can differ in the last digits",
    )
    p.add_argument(
        "--backend",
        choices=("native", "avr"),
        default="native",
        help="native: the firmware core built for the PC; avr: the Mega image under simavr",
    )
    p.add_argument("--jobs", type=int, default=2, help="trials at once (default: 2)")
    p.add_argument(
        "--keep",
        type=Path,
        default=None,
        metavar="DIR",
        help="record into DIR and keep the trials there (replacing this script's earlier ones; host study "
        "DIR reads them, without ground truth); default: a temporary folder",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = p.parse_args(argv)
    if not (math.isfinite(args.seconds) and math.isfinite(args.discard) and args.discard >= MIN_DISCARD_S):
        p.error(
            f"--seconds and --discard must be finite and --discard >= {MIN_DISCARD_S:g} (the recorded trial "
            f"begins and ends with idle rows), got {args.seconds:g}, {args.discard:g}"
        )
    if args.seconds - 2 * args.discard < 1.0:
        p.error(
            f"--seconds {args.seconds:g} leaves {args.seconds - 2 * args.discard:g} s after discarding "
            f"{args.discard:g} s at each end; at least 1 s must remain"
        )
    if args.jobs < 1:
        p.error(f"--jobs must be at least 1, got {args.jobs}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    t0 = time.monotonic()
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        results = run_all(args.keep, args.backend, args.seconds, args.discard, args.seed, args.jobs)
    else:
        with tempfile.TemporaryDirectory(prefix="twin_diversity_") as tmp:
            results = run_all(Path(tmp), args.backend, args.seconds, args.discard, args.seed, args.jobs)
    wall = time.monotonic() - t0
    source = "the lab's calibrated twin of the arm on the virtual rig, not the lab's arm"
    if args.json:
        print(
            json.dumps(
                {
                    "trial": {
                        "waveform": WAVEFORM,
                        "p0_psi": P0_PSI,
                        "pmax_psi": PMAX_PSI,
                        "period_s": PERIOD_S,
                        "seconds": args.seconds,
                        "discard_s": args.discard,
                        "backend": args.backend,
                        "seed": args.seed,
                    },
                    "pc1_definition": "largest eigenvalue / trace of the covariance of the pouch pressures (psi); "
                    "pc1_percent_zscored: of their correlation matrix",
                    "results": [asdict(r) | {"paper": paper(r.topology)} for r in results],
                    "wall_s": round(wall, 2),
                    "source": source,
                },
                indent=2,
            )
        )
    else:
        print(
            f"{WAVEFORM} trial, P0 = {P0_PSI:g} psi, p_max = {PMAX_PSI:g} psi, {args.seconds:g} s "
            f"(first and last {args.discard:g} s discarded), {args.backend} board, seed {args.seed}"
        )
        print("\n".join(table(results)))
        print("PC1_%: largest eigenvalue of the pouch pressures' covariance over its trace (--json: also z-scored).")
        print("paper: mean +/- SD over its 18 trials per topology; PC1 from its representative coupled trial.")
        calibrations = sorted({r.calibration for r in results if r.calibration})
        if calibrations:
            print(f"counts -> psi: {'; '.join(calibrations)} (pneumarc.calibration, from each trial's metadata).")
        print(f"These numbers come from {source}.")
        print(f"wall time {wall:.1f} s")
    failed = [r for r in results if not r.ok]
    for r in failed:
        print(f"{PROG}: {r.topology} trial failed: {r.error}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
