"""The sensor ablation (paper Sec. 4.3), fast: one Gram matrix per trial, subsets as its sub-blocks.

For every non-empty subset of the five pouches the study needs the test NMSE of the paper's
readout over that subset's tapped-delay features and the MC of its current state. Fitting
StandardScaler + Ridge afresh for each of the 31 subsets repeats most of the work: every
number a fit needs is a sub-block of the Gram matrix of all five pouches' features.

:class:`GramStats` holds, for one problem (features X, targets Y, a chronological split),
the centred cross-products on the training rows (centred on the training means: C = Xc'Xc,
Xc'Yc) and, on the test rows centred on the same means, X't X't, X't Y't, Σ Y't², with the test
targets' spread about their own mean. For a subset J of the feature columns:

- StandardScaler's means are the sub-vector of the full means, and its (population) scales
  σ_J = sqrt(diag(C)_J / n); a zero scale counts as 1, as scikit-learn's does;
- Ridge with an intercept on standardised features solves (Z'Z + αI) w = Z'y_c with
  Z'Z = C_JJ / σσ' and Z'y_c = (Xc'Yc)_J / σ (Z is centred, so the intercept is ȳ_train);
- the test residual is (y_t - ȳ) - X'c,J β with β = w / σ, so its sum of squares is
  Σ y't² - 2 β'(X't Y't)_J + β'(X't X't)_JJ β, and the NMSE (Eq. 8) divides it by the test
  targets' spread about their own mean.

Nothing is approximated: :func:`reference_scores`, the straightforward loop over scikit-learn,
gives the same NMSE and MC to 1e-9 (tests/host/test_study_ablation.py), and
:func:`bench` (``host study --bench``) times both on the paper's study size.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from sklearn.linear_model import Ridge
from sklearn.preprocessing import StandardScaler

from pneumarc.errors import PneumaError
from pneumarc.train.search import subsets as all_subsets
from pneumarc.train.ridge import nmse as _nmse

ALL_POUCHES = (0, 1, 2, 3, 4)

__all__ = ["ALL_POUCHES", "GramStats", "Problem", "SubsetScore", "all_subsets", "best_subsets", "bench",
           "feature_columns", "reference_scores", "subset_scores"]


def feature_columns(sensors: Sequence[int], lags: int, m_all: int = 5) -> np.ndarray:
    """The columns of a subset in the lag-major features of all ``m_all`` pouches (Eq. 6):
    feature ``k * m_all + i`` is pouch i, k ticks ago."""
    return np.array([k * m_all + s for k in range(lags) for s in sensors], dtype=np.intp)


@dataclass(frozen=True, eq=False)
class Problem:
    """One regression problem as arrays: features (n, p), targets (n, q), the first ``n_train`` train."""

    x: np.ndarray
    y: np.ndarray
    n_train: int

    def __post_init__(self) -> None:
        if self.x.ndim != 2 or self.y.ndim != 2 or len(self.x) != len(self.y):
            raise PneumaError(f"features {self.x.shape} and targets {self.y.shape}: expected (n, p) and (n, q)")
        if not 2 <= self.n_train <= len(self.x) - 2:
            raise PneumaError(f"{len(self.x)} samples, {self.n_train} to train: too few to train and test")


@dataclass(frozen=True, eq=False)
class GramStats:
    """What every subset's fit and score need (module docstring); see :meth:`of`."""

    n_train: int
    cxx: np.ndarray
    cxy: np.ndarray
    hxx: np.ndarray
    hxy: np.ndarray
    hyy: np.ndarray
    sst: np.ndarray

    @classmethod
    def of(cls, x: np.ndarray, y: np.ndarray, n_train: int) -> GramStats:
        """From features (n, p) and targets (n, q) or (n,); the first ``n_train`` rows train."""
        y2 = y.reshape(len(y), -1)
        Problem(x, y2, n_train)
        mx = x[:n_train].mean(axis=0)
        my = y2[:n_train].mean(axis=0)
        xtr = x[:n_train] - mx
        xte = x[n_train:] - mx
        yte = y2[n_train:] - my
        spread = y2[n_train:] - y2[n_train:].mean(axis=0)
        return cls(n_train, xtr.T @ xtr, xtr.T @ (y2[:n_train] - my), xte.T @ xte, xte.T @ yte,
                   np.einsum("ij,ij->j", yte, yte), np.einsum("ij,ij->j", spread, spread))

    def coef(self, cols: Sequence[int] | np.ndarray, alpha: float) -> np.ndarray:
        """β (|J|, q): the readout over columns ``cols`` on features centred by the training means."""
        j = np.asarray(cols, dtype=np.intp)
        sigma = np.sqrt(np.diag(self.cxx)[j] / self.n_train)
        sigma = np.where(sigma > 0, sigma, 1.0)
        a = self.cxx[np.ix_(j, j)] / np.outer(sigma, sigma)
        a[np.diag_indices_from(a)] += alpha
        rhs = self.cxy[j] / sigma[:, None]
        try:
            w = np.linalg.solve(a, rhs)
        except np.linalg.LinAlgError:
            raise PneumaError("the readout's normal equations are singular (alpha 0 on collinear features?)") from None
        return w / sigma[:, None]

    def sse(self, cols: Sequence[int] | np.ndarray, alpha: float) -> np.ndarray:
        """The test sum of squared errors (q,) of the readout over ``cols``."""
        j = np.asarray(cols, dtype=np.intp)
        b = self.coef(j, alpha)
        hb = self.hxx[np.ix_(j, j)] @ b
        return self.hyy - 2 * np.einsum("ij,ij->j", b, self.hxy[j]) + np.einsum("ij,ij->j", b, hb)

    def nmse(self, cols: Sequence[int] | np.ndarray, alpha: float) -> np.ndarray:
        """The test NMSE (q,) (Eq. 8); NaN where the test targets do not vary."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.sst > 0, self.sse(cols, alpha) / np.where(self.sst > 0, self.sst, 1.0), np.nan)

    def r2(self, cols: Sequence[int] | np.ndarray, alpha: float) -> np.ndarray:
        """The test R² (q,), 1 - NMSE."""
        return 1.0 - self.nmse(cols, alpha)


@dataclass(frozen=True)
class SubsetScore:
    """A subset's test NMSE (Eq. 8) and MC (Eq. 9) on one trial; None where not available."""

    sensors: tuple[int, ...]
    nmse: float | None
    mc: float | None


def _mc(r2: np.ndarray, delays: int) -> float:
    from pneumarc.study.metrics import memory_from_r2

    return memory_from_r2(r2.reshape(delays, -1))


def subset_scores(theta: GramStats | None, memory: GramStats | None, lags: int, delays: int, alpha: float,
                  sets: Sequence[tuple[int, ...]] | None = None) -> list[SubsetScore]:
    """Every subset's scores from one trial's two Gram matrices: ``theta`` over the lag-major
    features of all five pouches (None: no ground truth), ``memory`` over their current values
    with the delayed inputs as targets (None: no commands)."""
    out = []
    for s in sets if sets is not None else all_subsets():
        e = float(theta.nmse(feature_columns(s, lags), alpha)[0]) if theta is not None else None
        mc = _mc(memory.r2(list(s), alpha), delays) if memory is not None else None
        out.append(SubsetScore(tuple(s), e, mc))
    return out


def reference_scores(theta: Problem | None, memory: Problem | None, lags: int, delays: int, alpha: float,
                     sets: Sequence[tuple[int, ...]] | None = None) -> list[SubsetScore]:
    """The same scores the straightforward way: for each subset, StandardScaler + Ridge(alpha)
    fitted on its columns of the training rows, predicting the test rows, scored by NMSE; MC
    by one multi-target fit of every delayed input (a Ridge fit is column by column)."""
    out = []
    for s in sets if sets is not None else all_subsets():
        e = mc = None
        if theta is not None:
            j = feature_columns(s, lags)
            n = theta.n_train
            scaler = StandardScaler()
            ridge = Ridge(alpha=alpha).fit(scaler.fit_transform(theta.x[:n, j]), theta.y[:n, 0])
            e = _nmse(theta.y[n:, 0], ridge.predict(scaler.transform(theta.x[n:, j])))
        if memory is not None:
            n = memory.n_train
            scaler = StandardScaler()
            ridge = Ridge(alpha=alpha).fit(scaler.fit_transform(memory.x[:n, list(s)]), memory.y[:n])
            hat = ridge.predict(scaler.transform(memory.x[n:, list(s)]))
            truth = memory.y[n:]
            sse = np.sum((truth - hat) ** 2, axis=0)
            sst = np.sum((truth - truth.mean(axis=0)) ** 2, axis=0)
            mc = _mc(1.0 - sse / sst, delays)
        out.append(SubsetScore(tuple(s), e, mc))
    return out


def best_subsets(per_trial: Sequence[Sequence[SubsetScore]]) -> dict[int, tuple[int, ...]]:
    """For each sensor count m, the subset of lowest median test NMSE over the trials given
    (the paper: over the sealed trials); ties go to the first in :func:`all_subsets` order."""
    if not per_trial:
        raise PneumaError("no trials with ground truth to choose sensor subsets on")
    by_subset: dict[tuple[int, ...], list[float]] = {}
    for scores in per_trial:
        for sc in scores:
            if sc.nmse is not None:
                by_subset.setdefault(sc.sensors, []).append(sc.nmse)
    best: dict[int, tuple[int, ...]] = {}
    for s in all_subsets():
        if s not in by_subset:
            continue
        med = float(np.median(by_subset[s]))
        m = len(s)
        if m not in best or med < float(np.median(by_subset[best[m]])):
            best[m] = s
    return best


# --- benchmark ------------------------------------------------------------------------------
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


def bench(trials: int = 36, seconds: float = 200.0, rng: int | np.random.Generator | None = 0, repeat: int = 2,
          log: Callable[[str], None] = print) -> BenchResult:
    """Times the ablation of all 31 subsets (NMSE and MC) on ``trials`` synthetic trials of
    ``seconds``: the Gram way (building the Gram matrices included) and :func:`reference_scores`,
    on the same feature arrays (building them is timed apart), and checks they agree. Each way
    runs ``repeat`` times, with BLAS and OpenMP on one thread; the fastest run of each is the one
    compared."""
    from threadpoolctl import threadpool_limits  # scikit-learn's own dependency

    from pneumarc.study.analysis import LAGS, trial_problems
    from pneumarc.study.metrics import ALPHA, DELAYS
    from pneumarc.train.synthetic import synthetic_trial

    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    log(f"making {trials} synthetic trials of {seconds:g} s (pneumarc.train.synthetic; not timed) ...")
    data = []
    for i in range(trials):
        t = synthetic_trial(f"synthetic_{i:02d}", seconds, g, p0_psi=1.0 + i % 3, pmax_psi=(5.0, 10.0)[i % 2])
        t.ticks.update(_synthetic_commands(t.ticks["t_s"], (5.0, 10.0)[i % 2]))
        t.meta["trial"] = {"waveform": "circular"}
        data.append(t)
    t0 = time.perf_counter()
    problems = [trial_problems(t) for t in data]
    setup = time.perf_counter() - t0
    sets = all_subsets()

    def run_fast() -> list[list[SubsetScore]]:
        return [subset_scores(GramStats.of(p.theta.x, p.theta.y, p.theta.n_train),
                              GramStats.of(p.memory.x, p.memory.y, p.memory.n_train), LAGS, DELAYS, ALPHA, sets)
                for p in problems]

    def run_reference() -> list[list[SubsetScore]]:
        return [reference_scores(p.theta, p.memory, LAGS, DELAYS, ALPHA, sets) for p in problems]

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
    dn = max(abs(a.nmse - b.nmse) for fa, fb in zip(fast, ref, strict=True) for a, b in zip(fa, fb, strict=True))
    dm = max(abs(a.mc - b.mc) for fa, fb in zip(fast, ref, strict=True) for a, b in zip(fa, fb, strict=True))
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


def _synthetic_commands(t_s: np.ndarray, pmax_psi: float, period_s: float = 10.0) -> dict[str, np.ndarray]:
    """The circular waveform's three commands (Eq. 4) on the synthetic trial's ticks."""
    phases = (0.0, 2 * np.pi / 3, 4 * np.pi / 3)
    return {f"p_cmd_{s}_psi": pmax_psi / 2 * (1 + np.sin(2 * np.pi * t_s / period_s + ph))
            for s, ph in zip((2, 3, 4), phases, strict=True)}
