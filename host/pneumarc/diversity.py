"""Signal-diversity metrics of the pouch signals (paper, Sec. Evaluation Metrics).

Both take the signals as a 2-D array, one row per sample and one column per pouch
(``(n_samples, n_pouches)``, P1..P5 in that order for the rig):

- :func:`mean_pairwise_correlation`: the mean inter-pouch Pearson correlation
  ``r_bar = (1 / C(m, 2)) * sum_{i<j} r_ij`` of the z-scored signals. Z-scoring removes each
  pouch's offset and scale, so ``r_bar`` reflects waveform similarity only.
- :func:`pc1_variance_share`: the fraction of the total variance that the first principal
  component explains, ``lambda_1 / sum_i lambda_i`` with ``lambda_i`` the eigenvalues of the
  pouch-signal covariance matrix (the matrix the paper's participation ratio uses). With
  ``standardize=True`` the signals are z-scored first (PCA of the correlation matrix).

The paper reports them on the post-transient part of each trial (first and last 10 s of the
200 s dropped); cutting the window is the caller's job.

>>> import numpy as np
>>> t = np.linspace(0.0, 1.0, 200, endpoint=False)
>>> s = np.sin(2 * np.pi * t)
>>> x = np.column_stack([s, 2 * s + 1, -s])
>>> round(mean_pairwise_correlation(x), 6), round(pc1_variance_share(x), 6)
(-0.333333, 1.0)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pneumarc.errors import PneumaError

__all__ = ["correlation_matrix", "mean_pairwise_correlation", "pc1_variance_share"]

MIN_SAMPLES = 3  # two points always correlate perfectly; three are the least that can say anything


def _check_signals(signals: ArrayLike) -> np.ndarray:
    """``signals`` as a float array (n_samples, n_pouches), checked; raises PneumaError."""
    x = np.asarray(signals, dtype=float)
    if x.ndim != 2:
        raise PneumaError(f"pouch signals: expected a 2-D array (samples x pouches), got {x.ndim} dimension(s) "
                          f"of shape {x.shape}")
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
        raise PneumaError(f"pouch signals: pouch(es) {pouches} (1-based column) did not change over the "
                          f"{x.shape[0]} samples; a constant signal has no correlation")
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
    """The paper's r_bar: the mean of the Pearson correlations r_ij over the C(m, 2) pairs
    i < j of the m pouches, computed on z-scored signals. 1 for identical waveforms, about 0
    for independent ones; offsets and positive or negative gains per pouch change only signs."""
    r = correlation_matrix(signals)
    upper = np.triu_indices(r.shape[0], k=1)
    return float(r[upper].mean())


def pc1_variance_share(signals: ArrayLike, *, standardize: bool = False) -> float:
    """The fraction (0..1, not %) of the variance explained by the first principal component.

    ``lambda_1 / trace(C)``, with C the covariance of the pouch signals (``standardize=False``,
    the default: the signals' own units, so a pouch that swings more weighs more) or their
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
