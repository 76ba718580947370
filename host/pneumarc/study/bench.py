"""``host study --bench``: how long the sensor ablation takes on the paper's study size, the Gram way
(:mod:`pneumarc.study.ablation`) against scikit-learn for every subset, and how far apart they are.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits  # scikit-learn's own dependency

from pneumarc.study.ablation import all_subsets, reference_scores, subset_scores
from pneumarc.study.metrics import ALPHA, DELAYS
from pneumarc.study.per_trial import LAGS, TrialProblems, trial_problems
from pneumarc.study.regression import GramStats, Problem, SubsetScore
from pneumarc.train.synthetic import synthetic_trial


@dataclass
class BenchResult:
    trials: int
    seconds_per_trial: float
    subsets: int
    fast_s: float
    reference_s: float
    max_abs_nmse_diff: float
    max_abs_mc_diff: float
    setup_s: float = 0.0
    lines: list[str] = field(default_factory=list)

    @property
    def ratio(self) -> float:
        return self.reference_s / self.fast_s if self.fast_s > 0 else float("inf")


def bench(
    trials: int = 36,
    seconds: float = 200.0,
    rng: int | np.random.Generator | None = 0,
    repeat: int = 2,
    log: Callable[[str], None] = print,
) -> BenchResult:
    """Times the ablation of all 31 subsets (NMSE and MC) on ``trials`` synthetic trials of
    ``seconds``: the Gram way (building the Gram matrices included) and :func:`reference_scores`,
    on the same feature arrays (building them is timed apart), and checks they agree. Each way
    runs ``repeat`` times, with BLAS and OpenMP on one thread; the fastest run of each is the one
    compared."""
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    log(f"making {trials} synthetic trials of {seconds:g} s (pneumarc.train.synthetic; not timed) ...")
    data = []
    for i in range(trials):
        t = synthetic_trial(f"synthetic_{i:02d}", seconds, g, p0_psi=1.0 + i % 3, pmax_psi=(5.0, 10.0)[i % 2])
        t.ticks.update(_synthetic_commands(t.ticks["t_s"], (5.0, 10.0)[i % 2]))
        t.meta["trial"] = {"waveform": "circular"}
        data.append(t)
    t0 = time.perf_counter()
    problems = [_both(trial_problems(t)) for t in data]
    setup = time.perf_counter() - t0
    sets = all_subsets()

    def run_fast() -> list[list[SubsetScore]]:
        return [
            subset_scores(
                GramStats.of(th.x, th.y, th.n_train), GramStats.of(mem.x, mem.y, mem.n_train), LAGS, DELAYS, ALPHA, sets
            )
            for th, mem in problems
        ]

    def run_reference() -> list[list[SubsetScore]]:
        return [reference_scores(th, mem, LAGS, DELAYS, ALPHA, sets) for th, mem in problems]

    # Each runs `repeat` times, alternating, and the fastest counts: the first run of either pays
    # for memory the process has not touched yet (in a virtual machine most of the time).
    # Both single-threaded: on a small machine, scikit-learn's OpenMP threads spinning after a fit
    # and OpenBLAS's threads take each other's cores, and the times measure that instead.
    fast_times, ref_times = [], []
    with threadpool_limits(limits=1):
        for _ in range(max(1, repeat)):
            t1 = time.perf_counter()
            fast = run_fast()
            t2 = time.perf_counter()
            ref = run_reference()
            fast_times.append(t2 - t1)
            ref_times.append(time.perf_counter() - t2)
    dn = _largest_difference(fast, ref, "nmse")
    dm = _largest_difference(fast, ref, "mc")
    r = BenchResult(trials, seconds, len(sets), min(fast_times), min(ref_times), dn, dm, setup)
    r.lines = [
        f"ablation of {len(sets)} sensor subsets (test NMSE over 20 lags + MC over K = {DELAYS}) on {trials} trials "
        f"of {seconds:g} s, one thread:",
        f"  features and targets of every trial (shared by both): {setup:.2f} s",
        f"  one Gram matrix per trial, subsets as sub-blocks:       {r.fast_s:.3f} s "
        f"(runs: {', '.join(f'{t:.3f}' for t in fast_times)} s)",
        f"  StandardScaler + Ridge for every subset (scikit-learn): {r.reference_s:.2f} s "
        f"(runs: {', '.join(f'{t:.2f}' for t in ref_times)} s)",
        f"  ratio {r.ratio:.1f}x; largest difference: NMSE {dn:.1e}, MC {dm:.1e}",
    ]
    for line in r.lines:
        log(line)
    return r


def _both(p: TrialProblems) -> tuple[Problem, Problem]:
    """A synthetic trial's NMSE and MC problems: it always has ground truth and commands."""
    if p.theta is None or p.memory is None:
        raise AssertionError(
            f"{p.name}: a synthetic trial without {'θ' if p.theta is None else 'commands'}: "
            f"{p.theta_reason or p.memory_reason}"
        )
    return p.theta, p.memory


def _largest_difference(fast: list[list[SubsetScore]], ref: list[list[SubsetScore]], attr: str) -> float:
    """The largest |fast - reference| of ``attr`` (``nmse`` or ``mc``) over every trial and subset."""
    out = 0.0
    for fa, fb in zip(fast, ref, strict=True):
        for a, b in zip(fa, fb, strict=True):
            x, y = getattr(a, attr), getattr(b, attr)
            if x is None or y is None:
                raise AssertionError(f"{attr} of {a.sensors}: missing on a synthetic trial")
            out = max(out, abs(x - y))
    return out


def _synthetic_commands(t_s: np.ndarray, pmax_psi: float, period_s: float = 10.0) -> dict[str, np.ndarray]:
    """The circular waveform's three commands (Eq. 4) on the synthetic trial's ticks."""
    phases = (0.0, 2 * np.pi / 3, 4 * np.pi / 3)
    return {
        f"p_cmd_{s}_psi": pmax_psi / 2 * (1 + np.sin(2 * np.pi * t_s / period_s + ph))
        for s, ph in zip((2, 3, 4), phases, strict=True)
    }
