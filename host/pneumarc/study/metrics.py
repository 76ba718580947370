"""The paper's metrics (Sec. 3.2, Eqs. 8-12) on arrays: one function each.

Signals are ``(n_samples, n_pouches)`` arrays, P1..P5 in that order for the rig; the study
(:mod:`pneumarc.study.analysis`) passes the post-transient rows of a trial (the first and last
10 s dropped), pressures in psi.

- :func:`nmse` (Eq. 8) is the training pipeline's (:func:`pneumarc.train.nmse`): the mean of θ is
  the test set's own.
- :func:`memory_capacity` (Eq. 9): for each delay k = 1..K a fixed readout (the pipeline's
  StandardScaler + Ridge α = 0.01) reconstructs every input u_j(t - k) from the current state
  S(t) alone (no tapped delay), fitted on the first floor(0.7 n) samples and scored by R² on the
  rest; R²(k) is averaged over the inputs, floored at 0 and summed over k. Here R² is the
  coefficient of determination on the held-out samples, 1 - SSE / Σ (u - ū_test)², i.e.
  1 - NMSE of that reconstruction. The samples are those t whose K previous rows exist, the
  same set for every k. The fits go through :class:`pneumarc.study.ablation.GramStats`.
- :func:`mean_pairwise_correlation` (Eq. 10, r̄) and :func:`pc1_variance_share` are
  :mod:`pneumarc.diversity`'s.
- :func:`mean_ccc` (Eq. 11): Lin's concordance correlation coefficient averaged over the pairs
  i < j, **with population moments** (divisor n for means, variances and the covariance), as in
  Lin (1989): ρ_c = 2 σ_ij / (σ_i² + σ_j² + (μ_i - μ_j)²). With n - 1 in the (co)variances
  instead, the value changes by a factor close to 1 only when the means differ; the paper does
  not say which it used.
- :func:`participation_ratio` (Eq. 12): (Σ λ)² / Σ λ² of the eigenvalues of the pouch-signal
  covariance matrix (the divisor cancels).
- :func:`mean_sensitivity`: the mean over pouches of |b| of the least-squares line
  p_i = a + b·θ (psi/deg), on the rows with a valid θ.
- :func:`mean_pouch_std` (Fig. 4a) and :func:`bending_variability` (Sec. 4.2, "bending
  variability"): population standard deviations, of each pouch's pressure averaged over the
  pouches, and of θ.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike

from pneumarc.diversity import mean_pairwise_correlation, pc1_variance_share
from pneumarc.errors import PneumaError
from pneumarc.train.ridge import nmse

DELAYS = 40  # K: 0.4 s of input history at 100 Hz
ALPHA = 0.01  # the paper's fixed ridge penalty

__all__ = ["ALPHA", "DELAYS", "bending_variability", "delay_r2", "mean_ccc", "mean_pairwise_correlation",
           "mean_pouch_std", "mean_sensitivity", "memory_capacity", "memory_from_r2", "nmse", "participation_ratio",
           "pc1_variance_share"]


def _check_signals(signals: ArrayLike) -> np.ndarray:
    x = np.asarray(signals, dtype=float)
    if x.ndim != 2 or x.shape[1] < 2 or x.shape[0] < 3:
        raise PneumaError(f"pouch signals: expected (samples >= 3, pouches >= 2), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise PneumaError("pouch signals: NaN or infinite values")
    return x


def ccc(x: ArrayLike, y: ArrayLike) -> float:
    """Lin's concordance correlation of two signals, population moments (module docstring)."""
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
    """(Σ λ_i)² / Σ λ_i² over the eigenvalues of the pouch covariance (Eq. 12): 1 to m."""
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
    """The pouches' standard deviations (population), averaged (Fig. 4a)."""
    return float(np.mean(np.std(_check_signals(signals), axis=0)))


def bending_variability(theta: ArrayLike) -> float:
    """The standard deviation (population) of θ over the finite values."""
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


def delay_r2(state: ArrayLike, inputs: ArrayLike, delays: int = DELAYS, alpha: float = ALPHA,
             train_fraction: tuple[int, int] = (7, 10)) -> np.ndarray:
    """R² (delays, inputs) of reconstructing ``inputs[t - k]`` from ``state[t]``, k = 1..delays.

    ``state`` (T, m) and ``inputs`` (T, J) are rows of one contiguous series; the samples are
    t = delays .. T - 1, split chronologically (the first floor(7 n / 10) train)."""
    s = np.asarray(state, dtype=float)
    u = np.asarray(inputs, dtype=float)
    if s.ndim != 2 or u.ndim != 2 or len(s) != len(u):
        raise PneumaError(f"memory capacity: state {s.shape} and inputs {u.shape} must be (T, m) and (T, J)")
    from pneumarc.study.ablation import GramStats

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
    """Eq. 9 on a contiguous series: :func:`delay_r2` summed by :func:`memory_from_r2`."""
    return memory_from_r2(delay_r2(state, inputs, delays, alpha))
