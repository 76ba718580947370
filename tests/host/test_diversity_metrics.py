"""The signal-diversity metrics (pneumarc.diversity).

The metrics are checked against implementations written here (numpy's corrcoef on signals
z-scored by hand; PC1 from the SVD of the centred data and from the eigenvalues of numpy's
covariance), and against cases whose answers follow from the definitions alone.
"""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
import pytest

from pneumarc.diversity import correlation_matrix, mean_pairwise_correlation, pc1_variance_share
from pneumarc.errors import PneumaError

# --- independent implementations ------------------------------------------------------------
def ref_r_bar(x: np.ndarray) -> float:
    z = (x - x.mean(axis=0)) / x.std(axis=0)
    r = np.corrcoef(z, rowvar=False)
    m = x.shape[1]
    return sum(r[i, j] for i, j in combinations(range(m), 2)) / math.comb(m, 2)


def ref_pc1_svd(x: np.ndarray) -> float:
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    return float(s[0] ** 2 / np.sum(s**2))


def ref_pc1_eig(x: np.ndarray) -> float:
    lam = np.linalg.eigvals(np.cov(x, rowvar=False)).real
    return float(lam.max() / lam.sum())


def mixtures(seed: int, n: int, m: int, sources: int, noise: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    latent = rng.standard_normal((n, sources)).cumsum(axis=0)  # slow, like pressures
    mixing = rng.normal(size=(sources, m))
    offsets = rng.uniform(-5.0, 5.0, size=m)
    return latent @ mixing + offsets + noise * rng.standard_normal((n, m))


MIXTURES = [(1, 500, 5, 1, 0.01), (2, 2000, 5, 2, 0.1), (3, 300, 5, 5, 1.0), (4, 1000, 3, 2, 0.5),
            (5, 50, 5, 3, 0.0), (6, 18000, 5, 1, 0.05)]


@pytest.mark.parametrize(("seed", "n", "m", "sources", "noise"), MIXTURES)
def test_metrics_match_independent_implementations(seed: int, n: int, m: int, sources: int, noise: float) -> None:
    x = mixtures(seed, n, m, sources, noise)
    assert mean_pairwise_correlation(x) == pytest.approx(ref_r_bar(x), abs=1e-12)
    assert pc1_variance_share(x) == pytest.approx(ref_pc1_svd(x), abs=1e-12)
    assert pc1_variance_share(x) == pytest.approx(ref_pc1_eig(x), abs=1e-12)
    z = (x - x.mean(axis=0)) / x.std(axis=0)
    assert pc1_variance_share(x, standardize=True) == pytest.approx(ref_pc1_svd(z), abs=1e-12)
    assert np.allclose(correlation_matrix(x), np.corrcoef(x, rowvar=False), atol=1e-12)


# --- analytic cases -------------------------------------------------------------------------
N = 1000
_t = np.arange(N) / N
# Zero-mean, equal-variance and mutually orthogonal over whole periods: uncorrelated exactly.
A, B, C, D = (np.sin(2 * np.pi * 3 * _t), np.cos(2 * np.pi * 5 * _t), np.sin(2 * np.pi * 7 * _t),
              np.cos(2 * np.pi * 11 * _t))

# (name, columns, r_bar, PC1 share of the covariance, PC1 share of the correlation matrix),
# the answers worked out by hand from the definitions.
ANALYTIC = [
    # one waveform five times: every r_ij = 1; one mode holds all the variance
    ("identical", [A, A, A, A, A], 1.0, 1.0, 1.0),
    # offsets and positive gains leave z-scores alone; the covariance is still rank one
    ("offset and gain", [A, 2 * A + 1, 0.5 * A - 3, 10 * A, A + 100], 1.0, 1.0, 1.0),
    # one pouch inverted: 6 pairs at +1, 4 at -1 -> (6 - 4) / 10; still one mode
    ("one inverted", [A, A, A, A, -A], 0.2, 1.0, 1.0),
    # one pair identical, the rest uncorrelated: 1 / 10; eigenvalues 2, 1, 1, 1, 0 (var 1/2 each)
    ("one pair", [A, A, B, C, D], 0.1, 0.4, 0.4),
    # the pair at gains 1 and 3: variances 1, 9 in one direction -> 10 of 13; z-scored as before
    ("one pair, unequal gains", [A, 3 * A, B, C, D], 0.1, 10 / 13, 0.4),
    # nothing shared: r_bar 0; equal variance everywhere -> 1/5
    ("orthogonal", [A, B, C, D, np.sin(2 * np.pi * 13 * _t)], 0.0, 0.2, 0.2),
    # two pouches only: r_bar is r_12
    ("two pouches, opposite", [A, -A], -1.0, 1.0, 1.0),
]


@pytest.mark.parametrize(("name", "columns", "r_bar", "pc1", "pc1_z"), ANALYTIC, ids=[c[0] for c in ANALYTIC])
def test_analytic_cases(name: str, columns: list[np.ndarray], r_bar: float, pc1: float, pc1_z: float) -> None:
    x = np.column_stack(columns)
    assert mean_pairwise_correlation(x) == pytest.approx(r_bar, abs=1e-9), name
    assert pc1_variance_share(x) == pytest.approx(pc1, abs=1e-9), name
    assert pc1_variance_share(x, standardize=True) == pytest.approx(pc1_z, abs=1e-9), name


def test_independent_white_noise_is_uncorrelated_and_has_no_leading_mode() -> None:
    n, m = 20_000, 5
    x = np.random.default_rng(20240601).standard_normal((n, m))
    # Under independence each r_ij has standard error 1/sqrt(n) and the C(5,2) of them are
    # uncorrelated, so r_bar has standard error 1/sqrt(10 n) (0.0022 here): allow 4 of them.
    se = 1.0 / math.sqrt(math.comb(m, 2) * n)
    assert abs(mean_pairwise_correlation(x)) < 4 * se
    # The largest eigenvalue of a white sample covariance sits near (1 + sqrt(m/n))^2 times the
    # variance (Marchenko-Pastur edge), so the share is just above 1/5; never below it.
    share = pc1_variance_share(x)
    assert 1 / m <= share < (1 + 3 * math.sqrt(m / n)) ** 2 / m
    assert 1 / m <= pc1_variance_share(x, standardize=True) < (1 + 3 * math.sqrt(m / n)) ** 2 / m


def test_the_share_is_never_below_one_over_the_pouch_count() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        x = rng.standard_normal((rng.integers(3, 40), 5)) * rng.uniform(0.1, 10, size=5)
        assert 0.2 - 1e-12 <= pc1_variance_share(x) <= 1.0
        assert -1.0 <= mean_pairwise_correlation(x) <= 1.0


@pytest.mark.parametrize(("signals", "message"), [
    (A, r"2-D array"),
    (np.column_stack([A]), r"at least 2 pouches"),
    (np.column_stack([A, B])[:2], r"at least 3 samples"),
    (np.column_stack([A, B, np.where(_t < 0.5, C, np.nan)]), r"NaN or inf in pouch\(es\) \[3\]"),
])
def test_bad_signals_are_refused_naming_the_problem(signals: np.ndarray, message: str) -> None:
    for metric in (mean_pairwise_correlation, pc1_variance_share):
        with pytest.raises(PneumaError, match=message):
            metric(signals)


def test_a_pouch_that_never_moves_has_no_correlation_but_no_variance_either() -> None:
    x = np.column_stack([A, B, np.full(N, 3.0), C, D])
    with pytest.raises(PneumaError, match=r"pouch\(es\) \[3\] .* did not change"):
        mean_pairwise_correlation(x)
    with pytest.raises(PneumaError, match=r"pouch\(es\) \[3\] .* did not change"):
        pc1_variance_share(x, standardize=True)
    # The covariance is defined: four uncorrelated pouches of variance 1/2 and one of 0.
    assert pc1_variance_share(x) == pytest.approx(0.25, abs=1e-12)
