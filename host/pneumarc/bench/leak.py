"""``host bench leak``: with the sensing column charged and sealed, each pouch's decay over N seconds
after a settling time: its leak rate (psi/min, a line through the pressure) and time constant (a
line through log pressure), held to :data:`pneumarc.bench.limits.LEAK_TAU`; a pressure that rises
fails (README "Bench day").
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from pneumarc.bench import limits as L
from pneumarc.bench.analysis import POUCH_NAMES, Line, line_fit, stale_check, within
from pneumarc.bench.board_calibration import board_calibration
from pneumarc.bench.operator import Ask, ask_while_alive
from pneumarc.bench.report import BenchReport, Check, Figure, Limit, Verdict
from pneumarc.bench.session import EXIT_CODES, add_bench_arguments, collect, run_check
from pneumarc.bench.state import read_latest_charge
from pneumarc.bench.zero import non_negative
from pneumarc.calibration import POUCHES
from pneumarc.cli_types import positive_number
from pneumarc.device import Device
from pneumarc.errors import PneumaError

DEFAULT_SECONDS = 60.0
DEFAULT_PRESSURE_PSI = 2.0
"""The paper's middle P0, when no charge was recorded (``host bench charge``)."""
MIN_FRAMES = 3
RISING_SE = 3.0
"""A pressure that rises by more than this many standard errors of its slope is not a sealed column's."""

# The coupled column's fast relaxation once sealed, as the twin has it from the lab's trials (its
# calibration at P0 1, 2, 3 psi: 11.5 % in 12.75 s, 8.5 % in 16.6 s, 5.9 % in 18.46 s): the largest
# share with the slowest time constant, a bound on all three, and when it starts.
FAST_RELAXATION_SHARE = 0.115
FAST_RELAXATION_TAU_S = 18.5
RELAXATION_DELAY_S = 1.5
RELAXATION_BIAS = 0.1
"""How much of the limit's rate the fast relaxation may still add to a fit after the settle."""


def settle_for(share: float, tau_s: float, delay_s: float, limit_tau_s: float, bias: float) -> float:
    """The wait after the seal until a relaxation of ``share`` of the charge with ``tau_s`` (from
    ``delay_s`` on) falls to ``bias`` times the rate of a leak at ``limit_tau_s``: its rate
    ``share / tau_s * exp(-(t - delay_s) / tau_s)`` of the charge per second against ``bias / limit_tau_s``."""
    return delay_s + tau_s * math.log(share * limit_tau_s / (tau_s * bias))


DEFAULT_SETTLE_S = math.ceil(
    settle_for(FAST_RELAXATION_SHARE, FAST_RELAXATION_TAU_S, RELAXATION_DELAY_S, L.LEAK_TAU.value, RELAXATION_BIAS)
)
"""82 s: the coupled column's fast relaxation (11.5 %, 18.5 s, from 1.5 s after the seal) then adds
less than a tenth of the limit's rate; a sealed column needs only the 1.5 s."""


def prompt(pressure_psi: float) -> str:
    return f"charge the sensing column to {pressure_psi:g} psi, close its valves, then press Enter "


@dataclass(frozen=True)
class Decay:
    """One pouch's decay over the span: its mean pressure, the loss rate of a line through its
    pressure (psi/min, positive when it falls) and the time constant of a line through its log
    (s; inf when it does not fall), with their standard errors, and the time constant the rate
    gives at the mean pressure, ``mean / rate``."""

    pouch: str
    frames: int
    stale_frames: int
    start_psi: float
    mean_psi: float
    end_psi: float
    rate_psi_per_min: float
    rate_se_psi_per_min: float
    tau_s: float
    tau_se_s: float
    tau_from_rate_s: float

    @property
    def trial_loss_pct(self) -> float:
        """The share of its charge lost over the paper's trial at this time constant, in percent."""
        return trial_loss_pct(self.tau_s)

    @property
    def rising(self) -> bool:
        """Its pressure rises by more than :data:`RISING_SE` standard errors of the slope: a sealed
        column only loses charge, so it is still on its source or its valves are open."""
        return self.rate_psi_per_min < -RISING_SE * self.rate_se_psi_per_min  # False with NaN


def trial_loss_pct(tau_s: float, trial_s: float = L.PAPER_TRIAL_S) -> float:
    """``100 * (1 - exp(-trial_s / tau_s))``: 0 for no leak (inf), NaN for NaN."""
    if math.isnan(tau_s):
        return math.nan
    return 100.0 * (1.0 - math.exp(-trial_s / tau_s)) if tau_s > 0 else 100.0


def _tau(line: Line) -> tuple[float, float]:
    """The time constant of a line through log pressure (-1 / slope) and its standard error."""
    k = line.slope
    if math.isnan(k):
        return math.nan, math.nan
    if k >= 0:
        return math.inf, math.nan
    return -1.0 / k, line.slope_se / (k * k)


def fit_decay(pouch: str, t_s: np.ndarray, psi: np.ndarray, stale: np.ndarray | None = None) -> Decay:
    """:class:`Decay` of one pouch's pressure ``psi`` (n,) at times ``t_s`` (n,), the frames
    where ``stale`` is True left out. The time constant comes from the log when every fresh
    pressure is above 0, else from the rate; NaN everywhere with fewer than 3 fresh frames."""
    t_s = np.asarray(t_s, dtype=float)
    psi = np.asarray(psi, dtype=float)
    stale = np.zeros(len(t_s), dtype=bool) if stale is None else np.asarray(stale, dtype=bool)
    fresh = ~stale
    t, p = t_s[fresh], psi[fresh]
    n_stale = int(stale.sum())
    if len(p) < MIN_FRAMES:
        nan = math.nan
        return Decay(pouch, len(t_s), n_stale, nan, nan, nan, nan, nan, nan, nan, nan)
    line = line_fit(t, p)
    rate = -line.slope * 60.0
    mean = float(p.mean())
    tau_rate = mean / (rate / 60.0) if rate > 0 else math.inf
    if np.all(p > 0):
        tau, tau_se = _tau(line_fit(t, np.log(p)))
    else:  # a log needs positive pressures: the rate's, whose error is the rate's share of it
        tau = tau_rate
        tau_se = tau_rate * line.slope_se * 60.0 / rate if rate > 0 else math.nan
    ends = [float(line.slope * x + line.intercept) for x in (t[0], t[-1])]
    return Decay(
        pouch=pouch,
        frames=len(t_s),
        stale_frames=n_stale,
        start_psi=ends[0],
        mean_psi=mean,
        end_psi=ends[1],
        rate_psi_per_min=rate,
        rate_se_psi_per_min=line.slope_se * 60.0,
        tau_s=tau,
        tau_se_s=tau_se,
        tau_from_rate_s=tau_rate,
    )


def at_least(value: float, limit: Limit) -> Verdict:
    """PASS when ``value`` is at least the limit (inf included); FAIL below it or NaN."""
    return "PASS" if not math.isnan(value) and value >= limit.value else "FAIL"


def limit_rate_psi_per_min(pressure_psi: float, tau_s: float = L.LEAK_TAU.value) -> float:
    """The loss rate of a leak at ``tau_s`` at ``pressure_psi``: ``pressure / tau``, per minute."""
    return pressure_psi / tau_s * 60.0


def charge_check(d: Decay, pressure_psi: float | None) -> Check:
    """That the pouch is charged (its mean at least :data:`~pneumarc.bench.limits.LEAK_MIN_CHARGE`)
    and, with ``pressure_psi`` (--pressure), within :data:`~pneumarc.bench.limits.LEAK_PRESSURE_OFF` of it."""
    if at_least(d.mean_psi, L.LEAK_MIN_CHARGE) == "FAIL":
        why = "not charged: vented or open, nothing to judge a leak by"
        return Check(d.pouch, "charge", d.mean_psi, "psi", "FAIL", L.LEAK_MIN_CHARGE, why)
    if pressure_psi is None:
        return Check(d.pouch, "charge", d.mean_psi, "psi", "PASS", L.LEAK_MIN_CHARGE, "mean over the span")
    off = d.mean_psi - pressure_psi
    verdict = within(off, L.LEAK_PRESSURE_OFF)
    why = f"mean over the span, {off:+.3f} psi from --pressure {pressure_psi:g}"
    if verdict == "FAIL":
        why += ": charged to another pressure, still on a source at another, or a sensor that reads wrong"
    return Check(d.pouch, "charge", d.mean_psi, "psi", verdict, L.LEAK_PRESSURE_OFF, why)


def leak_checks(decays: Sequence[Decay], pressure_psi: float | None = None) -> list[Check]:
    """Per pouch: its stale frames, that it is charged (near ``pressure_psi`` when given), its leak
    rate and its time constant; the rate is judged through the time constant (the same decay; its
    limit depends on the pressure), and a pressure that rises fails both."""
    checks = []
    for d in decays:
        checks.append(stale_check(d.pouch, d.stale_frames, d.frames))
        charge = charge_check(d, pressure_psi)
        checks.append(charge)
        if math.isnan(d.rate_psi_per_min):
            why = f"fewer than {MIN_FRAMES} fresh frames"
            checks.append(Check(d.pouch, "leak rate", math.nan, "psi/min", "FAIL", None, why))
            checks.append(Check(d.pouch, "time constant", math.nan, "s", "FAIL", L.LEAK_TAU, why))
            continue
        charged = at_least(d.mean_psi, L.LEAK_MIN_CHARGE) == "PASS"
        verdict = at_least(d.tau_s, L.LEAK_TAU) if charged and not d.rising else "FAIL"
        limit_rate = limit_rate_psi_per_min(d.mean_psi)
        rate_note = (
            f"+/- {d.rate_se_psi_per_min:.2g}; at {d.mean_psi:.3f} psi the time constant's limit is "
            f"{limit_rate:.3g} psi/min"
        )
        if d.rising:
            rising = (
                f"rising: the column is not sealed, or still on its source ({-d.rate_psi_per_min:+.3g} psi/min, "
                f"over {RISING_SE:g} standard errors of {d.rate_se_psi_per_min:.2g})"
            )
            rate_note = tau_note = rising
        elif math.isinf(d.tau_s):
            tau_note = "no decay: it does not lose charge"
        else:
            tau_note = (
                f"+/- {d.tau_se_s:.2g}; {d.trial_loss_pct:.1f} % of its charge lost over the paper's "
                f"{L.PAPER_TRIAL_S:g} s trial (at most {L.LEAK_TRIAL_LOSS * 100:g} %)"
            )
        checks.append(Check(d.pouch, "leak rate", d.rate_psi_per_min, "psi/min", verdict, None, rate_note))
        checks.append(Check(d.pouch, "time constant", d.tau_s, "s", verdict, L.LEAK_TAU, tau_note))
    return checks


def leak_figure(
    t_s: np.ndarray, psi: np.ndarray, stale: np.ndarray, decays: Sequence[Decay], checks: Sequence[Check]
) -> Figure:
    """Per pouch, against time: its pressure (fresh frames), the fitted line and the fitted
    exponential, what a leak at the limit would lose from the same start, and its verdict (from ``checks``)."""
    failed = {c.subject for c in checks if c.verdict == "FAIL"}

    def draw(path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        n = len(decays)
        fig, axes = plt.subplots(n, 1, figsize=(8, 1.6 * n + 0.8), sharex=True, squeeze=False)
        for i, d in enumerate(decays):
            ax = axes[i, 0]
            fresh = ~np.asarray(stale[:, i], dtype=bool)
            t, y = t_s[fresh], psi[fresh, i]
            ax.plot(t, y, lw=0.5, color="#333333", label="pressure")
            if len(t) >= MIN_FRAMES and math.isfinite(d.rate_psi_per_min):
                ends = np.array([t[0], t[-1]])
                ax.plot(
                    ends,
                    d.start_psi - d.rate_psi_per_min / 60.0 * (ends - t[0]),
                    color="#d95f02",
                    lw=1.0,
                    label="line fit",
                )
                if math.isfinite(d.tau_s) and d.tau_s > 0:
                    ax.plot(
                        t,
                        d.start_psi * np.exp(-(t - t[0]) / d.tau_s),
                        "--",
                        color="#7570b3",
                        lw=0.9,
                        label="exponential fit",
                    )
                ax.plot(
                    t,
                    d.start_psi * np.exp(-(t - t[0]) / L.LEAK_TAU.value),
                    ":",
                    color="#e7298a",
                    lw=0.9,
                    label=f"at the limit (tau {L.LEAK_TAU.value:g} s)",
                )
            ax.set_ylabel(f"{d.pouch} psi")
            tau = "inf" if math.isinf(d.tau_s) else f"{d.tau_s:.0f} s"
            verdict = "FAIL" if d.pouch in failed else "PASS"
            ax.set_title(f"{d.pouch}: {d.rate_psi_per_min:.4f} psi/min, tau {tau}: {verdict}", fontsize=8, loc="left")
        axes[0, 0].legend(fontsize=7, loc="upper right")
        axes[-1, 0].set_xlabel("device time after the settle (s)")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)

    return draw


def pressure_for(args: argparse.Namespace) -> tuple[float, str]:
    """The pressure to ask for: --pressure, else the latest charge's P0, else the paper's middle P0."""
    if args.pressure is not None:
        return args.pressure, "--pressure"
    try:
        state = read_latest_charge(args.out)
    except PneumaError as e:
        print(f"WARNING: {e}", file=sys.stderr)
        state = None
    if state is not None:
        return state.p0_psi, f"the latest charge ({state.written:%Y-%m-%d %H:%M} UTC, {state.topology})"
    return DEFAULT_PRESSURE_PSI, "the default"


def measure(device: Device, args: argparse.Namespace, ask: Ask | None = None) -> tuple[BenchReport, Figure | None]:
    """The leak check on ``device``: outputs to zero, the operator asked to charge and seal the
    column (unless ``args.yes``), ``args.seconds`` of telemetry after ``args.settle``, a decay per pouch."""
    pressure, why = pressure_for(args)
    calibration, record = board_calibration(device)
    print(f"leak at {pressure:g} psi ({why}); psi through {calibration.source}", file=sys.stderr)
    if not device.stop_outputs(attempts=2):
        raise PneumaError("the board did not acknowledge stop: the leak check holds the arm at zero outputs")
    if not args.yes:
        ask_while_alive(device, ask, prompt(pressure))
    print(f"waiting {args.settle:g} s for the column to settle, then {args.seconds:g} s of decay", file=sys.stderr)
    tel = collect(device, args.seconds, settle_s=args.settle)
    stale = np.column_stack([tel.stale(i) for i in range(POUCHES)])
    psi = calibration.counts_to_psi(tel.counts)
    decays = [fit_decay(name, tel.t_s, psi[:, i], stale[:, i]) for i, name in enumerate(POUCH_NAMES)]
    checks = leak_checks(decays, args.pressure)
    report = BenchReport(
        "leak",
        checks,
        data={
            "pressure_psi": pressure,
            "pressure_from": why,
            "seconds": args.seconds,
            "settle_s": args.settle,
            "frames": len(tel.t_s),
            "calibration": calibration.to_dict(),
            "calibration_board": None if record is None else record.board(),
            "pouches": [{**asdict(d), "trial_loss_pct": d.trial_loss_pct, "rising": d.rising} for d in decays],
        },
    )
    return report, leak_figure(tel.t_s, psi, stale, decays, checks)


def run(args: argparse.Namespace) -> int:
    return run_check(args, measure)


def register(checks: argparse._SubParsersAction) -> None:
    p = checks.add_parser(
        "leak",
        help="with the column charged and sealed: each pouch's leak rate and time constant",
        description="With the sensing column charged to --pressure and its valves closed (the operator\n"
        "is asked to, unless --yes: after host bench charge it is), the outputs at zero, wait\n"
        "--settle, then fit each pouch's decay over --seconds: the leak rate (psi/min, a line\n"
        "through the pressure) and the time constant (a line through its log). A pouch passes\n"
        f"when it loses at most {L.LEAK_TRIAL_LOSS * 100:g} % of its charge over the paper's "
        f"{L.PAPER_TRIAL_S:g} s trial (a time\n"
        f"constant of {L.LEAK_TAU.value:g} s or more; pneumarc.bench.limits); a pouch whose pressure rises\n"
        f"(more than {RISING_SE:g} standard errors of its slope) fails: the column is not sealed. A report JSON\n"
        "and a PNG of each pouch's pressure with the fits.",
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bench_arguments(p)
    p.add_argument(
        "--seconds",
        type=positive_number,
        default=DEFAULT_SECONDS,
        metavar="N",
        help=f"device seconds of decay to fit (default: {DEFAULT_SECONDS:g})",
    )
    p.add_argument(
        "--settle",
        type=non_negative,
        default=DEFAULT_SETTLE_S,
        metavar="S",
        help=f"device seconds to wait after the seal before that (default: {DEFAULT_SETTLE_S:g}: a coupled column's "
        "fast relaxation, 6-11.5 %% of its charge in 13-18.5 s, then adds under a tenth of the limit's rate; a sealed "
        "column needs 2)",
    )
    p.add_argument(
        "--pressure",
        type=positive_number,
        default=None,
        metavar="PSI",
        help=f"the charge to ask the operator for (default: the latest host bench charge's P0, else "
        f"{DEFAULT_PRESSURE_PSI:g}); given, each pouch's mean must be within {L.LEAK_PRESSURE_OFF.value:g} psi of it",
    )
    p.add_argument("--yes", action="store_true", help="the column is charged and sealed already: do not ask")
    p.set_defaults(func=run)
