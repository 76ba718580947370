"""The paper's metrics (Sec. 3.2, Eqs. 8-12) on arrays, one function each: NMSE, MC, r̄, PC1, CCC, PR,
sensitivity and the spreads of Fig. 4a and Sec. 4.2.

Signals are ``(n_samples, n_pouches)`` arrays, P1..P5 in that order for the rig, pressures in psi;
cutting a trial's window (the first and last 10 s dropped) is the caller's (:mod:`pneumarc.study.per_trial`).
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike

from pneumarc.errors import PneumaError
from pneumarc.study.regression import GramStats
from pneumarc.train.ridge import nmse  # Eq. 8, the training pipeline's: the mean of θ is the test set's own

DELAYS = 40  # K: 0.4 s of input history at 100 Hz
ALPHA = 0.01  # the paper's fixed ridge penalty

MIN_SAMPLES = 3  # two points always correlate perfectly; three are the least that can say anything

__all__ = [
    "ALPHA",
    "DELAYS",
    "bending_variability",
    "ccc",
    "correlation_matrix",
    "delay_r2",
    "lagged_targets",
    "mean_ccc",
    "mean_pairwise_correlation",
    "mean_pouch_std",
    "mean_sensitivity",
    "memory_capacity",
    "memory_from_r2",
    "nmse",
    "participation_ratio",
    "pc1_variance_share",
]


def _check_signals(signals: ArrayLike) -> np.ndarray:
    """``signals`` as a float array (n_samples, n_pouches), checked; raises PneumaError."""
    x = np.asarray(signals, dtype=float)
    if x.ndim != 2:
        raise PneumaError(
            f"pouch signals: expected a 2-D array (samples x pouches), got {x.ndim} dimension(s) of shape {x.shape}"
        )
    n, m = x.shape
    if m < 2:
        raise PneumaError(f"pouch signals: expected at least 2 pouches (columns), got {m}")
    if n < MIN_SAMPLES:
        raise PneumaError(f"pouch signals: expected at least {MIN_SAMPLES} samples (rows), got {n}")
    if not np.all(np.isfinite(x)):
        bad = sorted({int(j) + 1 for j in np.nonzero(~np.isfinite(x))[1]})
        raise PneumaError(f"pouch signals: expected finite values, got NaN or inf in pouch(es) {bad}")
    return x


def _centred_unit_columns(x: np.ndarray) -> np.ndarray:
    """Each column minus its mean, scaled to unit Euclidean norm (a z-score up to a factor
    sqrt(n), which cancels in a correlation). A constant column has no correlation: error."""
    centred = x - x.mean(axis=0)
    norms = np.linalg.norm(centred, axis=0)
    # A column that is constant up to rounding of its mean: relative to its own magnitude.
    scale = np.maximum(np.abs(x).max(axis=0), np.finfo(float).tiny)
    flat = norms <= np.sqrt(x.shape[0]) * scale * 1e-12
    if np.any(flat):
        pouches = [int(j) + 1 for j in np.nonzero(flat)[0]]
        raise PneumaError(
            f"pouch signals: pouch(es) {pouches} (1-based column) did not change over the "
            f"{x.shape[0]} samples; a constant signal has no correlation"
        )
    return centred / norms


def correlation_matrix(signals: ArrayLike) -> np.ndarray:
    """The (n_pouches, n_pouches) Pearson correlation matrix of the z-scored signals.

    Raises PneumaError for a signal array that is not (samples >= 3, pouches >= 2), holds a
    non-finite value, or has a pouch that never changes.
    """
    u = _centred_unit_columns(_check_signals(signals))
    r = u.T @ u
    np.fill_diagonal(r, 1.0)
    return np.clip(r, -1.0, 1.0)


def mean_pairwise_correlation(signals: ArrayLike) -> float:
    """The paper's r_bar (Eq. 10): the mean of the Pearson correlations r_ij over the C(m, 2) pairs
    i < j of the m pouches, computed on z-scored signals. 1 for identical waveforms, about 0
    for independent ones; offsets and positive or negative gains per pouch change only signs.

    >>> t = np.linspace(0.0, 1.0, 200, endpoint=False)
    >>> s = np.sin(2 * np.pi * t)
    >>> x = np.column_stack([s, 2 * s + 1, -s])
    >>> round(mean_pairwise_correlation(x), 6), round(pc1_variance_share(x), 6)
    (-0.333333, 1.0)
    """
    r = correlation_matrix(signals)
    upper = np.triu_indices(r.shape[0], k=1)
    return float(r[upper].mean())


def pc1_variance_share(signals: ArrayLike, *, standardize: bool = False) -> float:
    """The fraction (0..1, not %) of the variance explained by the first principal component.

    ``lambda_1 / trace(C)``, with C the covariance of the pouch signals (``standardize=False``,
    the default, the matrix the participation ratio uses: the signals' own units, so a pouch
    that swings more weighs more) or their
    correlation matrix (``standardize=True``). 1 when the pouches move as one mode;
    1 / n_pouches at the least (equal variance in every direction). A pouch that never
    moves counts with zero variance; ``standardize=True`` refuses it, as r_bar does.
    """
    x = _check_signals(signals)
    if standardize:
        c = correlation_matrix(x)
    else:
        centred = x - x.mean(axis=0)
        c = centred.T @ centred / (x.shape[0] - 1)
    total = float(np.trace(c))
    if not total > 0.0:
        raise PneumaError(f"pouch signals: no variance over the {x.shape[0]} samples; PC1 share undefined")
    largest = float(np.linalg.eigvalsh(c)[-1])
    return min(1.0, largest / total)


def ccc(x: ArrayLike, y: ArrayLike) -> float:
    """Lin's concordance correlation of two signals, **with population moments** (divisor n for
    the means, variances and the covariance), as in Lin (1989): ρ_c = 2 σ_ij / (σ_i² + σ_j² + (μ_i - μ_j)²).
    With n - 1 in the (co)variances instead, the value changes by a factor close to 1 only when
    the means differ; the paper does not say which it used."""
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ma, mb = a.mean(), b.mean()
    va, vb = np.mean((a - ma) ** 2), np.mean((b - mb) ** 2)
    cov = np.mean((a - ma) * (b - mb))
    denom = va + vb + (ma - mb) ** 2
    if not denom > 0:
        raise PneumaError("CCC: both signals are the same constant")
    return float(2 * cov / denom)


def mean_ccc(signals: ArrayLike) -> float:
    """The paper's ρ̄_c: Lin's CCC averaged over the C(m, 2) pairs of pouches (Eq. 11)."""
    x = _check_signals(signals)
    return float(np.mean([ccc(x[:, i], x[:, j]) for i, j in combinations(range(x.shape[1]), 2)]))


def participation_ratio(signals: ArrayLike) -> float:
    """(Σ λ_i)² / Σ λ_i² over the eigenvalues of the pouch covariance (Eq. 12; the divisor cancels): 1 to m."""
    x = _check_signals(signals)
    c = np.cov(x, rowvar=False)
    lam = np.clip(np.linalg.eigvalsh(c), 0.0, None)
    if not lam.sum() > 0:
        raise PneumaError("participation ratio: the pouch signals do not vary")
    return float(lam.sum() ** 2 / np.sum(lam**2))


def mean_sensitivity(signals: ArrayLike, theta: ArrayLike) -> float:
    """Mean over pouches of |slope| of the least-squares fit p_i = a + b·θ (psi/deg)."""
    x = _check_signals(signals)
    t = np.asarray(theta, dtype=float)
    if t.shape != (x.shape[0],) or not np.all(np.isfinite(t)):
        raise PneumaError(f"sensitivity: expected {x.shape[0]} finite angles, got shape {t.shape}")
    tc = t - t.mean()
    spread = float(tc @ tc)
    if not spread > 0:
        raise PneumaError("sensitivity: θ does not change")
    slopes = tc @ (x - x.mean(axis=0)) / spread
    return float(np.mean(np.abs(slopes)))


def mean_pouch_std(signals: ArrayLike) -> float:
    """The pouches' standard deviations (population), averaged (Fig. 4a's pouch spread)."""
    return float(np.mean(np.std(_check_signals(signals), axis=0)))


def bending_variability(theta: ArrayLike) -> float:
    """The standard deviation (population) of θ over the finite values (Sec. 4.2, "bending variability")."""
    t = np.asarray(theta, dtype=float)
    t = t[np.isfinite(t)]
    if len(t) < 2:
        raise PneumaError("bending variability: fewer than 2 valid angles")
    return float(np.std(t))


def memory_from_r2(r2: ArrayLike) -> float:
    """Eq. 9 from the R² table (K delays x inputs): Σ_k max(0, mean_j R²(k, j))."""
    a = np.asarray(r2, dtype=float)
    if a.ndim != 2:
        raise PneumaError(f"memory capacity: expected R² as (delays, inputs), got shape {a.shape}")
    return float(np.sum(np.maximum(0.0, a.mean(axis=1))))


def delay_r2(
    state: ArrayLike,
    inputs: ArrayLike,
    delays: int = DELAYS,
    alpha: float = ALPHA,
    train_fraction: tuple[int, int] = (7, 10),
) -> np.ndarray:
    """R² (delays, inputs) of reconstructing ``inputs[t - k]`` from ``state[t]``, k = 1..delays.

    ``state`` (T, m) and ``inputs`` (T, J) are rows of one contiguous series; the samples are
    t = delays .. T - 1, split chronologically (the first floor(7 n / 10) train)."""
    s = np.asarray(state, dtype=float)
    u = np.asarray(inputs, dtype=float)
    if s.ndim != 2 or u.ndim != 2 or len(s) != len(u):
        raise PneumaError(f"memory capacity: state {s.shape} and inputs {u.shape} must be (T, m) and (T, J)")
    t = np.arange(delays, len(s))
    if len(t) < 4:
        raise PneumaError(f"memory capacity: {len(s)} rows, too few for {delays} delays")
    targets = lagged_targets(u, t, delays)
    n_train = len(t) * train_fraction[0] // train_fraction[1]
    stats = GramStats.of(s[t], targets, n_train)
    return stats.r2(tuple(range(s.shape[1])), alpha).reshape(delays, u.shape[1])


def lagged_targets(u: np.ndarray, rows: np.ndarray, delays: int) -> np.ndarray:
    """(n, delays * J): column (k - 1) * J + j is input j at row ``rows - k``, k = 1..delays."""
    return np.concatenate([u[rows - k] for k in range(1, delays + 1)], axis=1)


def memory_capacity(state: ArrayLike, inputs: ArrayLike, delays: int = DELAYS, alpha: float = ALPHA) -> float:
    """The memory capacity (Eq. 9) of a contiguous series: :func:`delay_r2` summed by :func:`memory_from_r2`.

    For each delay k = 1..K a fixed readout (the pipeline's StandardScaler + Ridge α = 0.01)
    reconstructs every input u_j(t - k) from the current state S(t) alone (no tapped delay),
    fitted on the first floor(0.7 n) samples and scored by R² on the rest; R²(k) is averaged over
    the inputs, floored at 0 and summed over k. R² is the coefficient of determination on the
    held-out samples, 1 - SSE / Σ (u - ū_test)², i.e. 1 - NMSE of that reconstruction. The samples
    are those t whose K previous rows exist, the same set for every k; the fits go through
    :class:`pneumarc.study.regression.GramStats`."""
    return memory_from_r2(delay_r2(state, inputs, delays, alpha))
