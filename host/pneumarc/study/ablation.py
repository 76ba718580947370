"""The sensor ablation (paper Sec. 4.3), fast: every pouch subset's test NMSE and MC from one Gram matrix
per trial (:class:`pneumarc.study.regression.GramStats`), beside :func:`reference_scores`, the same
scores the straightforward way with scikit-learn; :mod:`pneumarc.study.bench` times the two.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.study.metrics import memory_from_r2
from pneumarc.study.regression import GramStats, Problem, SubsetScore
from pneumarc.train.ridge import nmse as _nmse
from pneumarc.train.search import subsets as all_subsets

__all__ = ["all_subsets", "best_subsets", "feature_columns", "reference_scores", "subset_scores"]


def feature_columns(sensors: Sequence[int], lags: int, m_all: int = 5) -> np.ndarray:
    """The columns of a subset in the lag-major features of all ``m_all`` pouches (Eq. 6):
    feature ``k * m_all + i`` is pouch i, k ticks ago."""
    return np.array([k * m_all + s for k in range(lags) for s in sensors], dtype=np.intp)


def _mc(r2: np.ndarray, delays: int) -> float:
    return memory_from_r2(r2.reshape(delays, -1))


def subset_scores(
    theta: GramStats | None,
    memory: GramStats | None,
    lags: int,
    delays: int,
    alpha: float,
    sets: Sequence[tuple[int, ...]] | None = None,
) -> list[SubsetScore]:
    """Every subset's scores from one trial's two Gram matrices: ``theta`` over the lag-major
    features of all five pouches (None: no ground truth), ``memory`` over their current values
    with the delayed inputs as targets (None: no commands)."""
    out = []
    for s in sets if sets is not None else all_subsets():
        e = float(theta.nmse(feature_columns(s, lags), alpha)[0]) if theta is not None else None
        mc = _mc(memory.r2(list(s), alpha), delays) if memory is not None else None
        out.append(SubsetScore(tuple(s), e, mc))
    return out


def reference_scores(
    theta: Problem | None,
    memory: Problem | None,
    lags: int,
    delays: int,
    alpha: float,
    sets: Sequence[tuple[int, ...]] | None = None,
) -> list[SubsetScore]:
    """The same scores the straightforward way: for each subset, StandardScaler + Ridge(alpha)
    fitted on its columns of the training rows, predicting the test rows, scored by NMSE; MC
    by one multi-target fit of every delayed input (a Ridge fit is column by column)."""
    from sklearn.linear_model import Ridge  # here: scikit-learn is 2 s of every `host` start
    from sklearn.preprocessing import StandardScaler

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
