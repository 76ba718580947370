"""The study's regression problems as arrays, and the Gram statistics that fit and score the paper's
readout (StandardScaler + Ridge) on any subset of their feature columns; a subset's scores.

A leaf of :mod:`pneumarc.study`: it imports numpy and :mod:`pneumarc.errors` only, so the metrics,
the ablation and the per-trial analysis all share these types without importing one another.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pneumarc.errors import PneumaError

ALL_POUCHES = (0, 1, 2, 3, 4)

__all__ = ["ALL_POUCHES", "GramStats", "Problem", "SubsetScore"]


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
    """What every column subset's fit and test score need, from one pass over a :class:`Problem`.

    Fitting StandardScaler + Ridge afresh for each subset repeats most of the work: every number
    a fit needs is a sub-block of the Gram matrix of all the features. This holds the centred
    cross-products on the training rows (centred on the training means: C = Xc'Xc, Xc'Yc) and,
    on the test rows centred on the same means, X't X't, X't Y't, Σ Y't², with the test targets'
    spread about their own mean. For a subset J of the feature columns:

    - StandardScaler's means are the sub-vector of the full means, and its (population) scales
      σ_J = sqrt(diag(C)_J / n); a zero scale counts as 1, as scikit-learn's does;
    - Ridge with an intercept on standardised features solves (Z'Z + αI) w = Z'y_c with
      Z'Z = C_JJ / σσ' and Z'y_c = (Xc'Yc)_J / σ (Z is centred, so the intercept is ȳ_train);
    - the test residual is (y_t - ȳ) - X'c,J β with β = w / σ, so its sum of squares is
      Σ y't² - 2 β'(X't Y't)_J + β'(X't X't)_JJ β, and the NMSE (Eq. 8) divides it by the test
      targets' spread about their own mean.

    Nothing is approximated: :func:`pneumarc.study.ablation.reference_scores`, the straightforward
    loop over scikit-learn, gives the same NMSE and MC to 1e-9 (tests/host/test_study_ablation.py).
    """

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
        return cls(
            n_train,
            xtr.T @ xtr,
            xtr.T @ (y2[:n_train] - my),
            xte.T @ xte,
            xte.T @ yte,
            np.einsum("ij,ij->j", yte, yte),
            np.einsum("ij,ij->j", spread, spread),
        )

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
