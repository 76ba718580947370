"""The paper's statistics (Sec. 4), written out: Wilcoxon signed-rank, Kruskal-Wallis, Spearman, summaries.

Each p-value follows the usual convention (scipy.stats's defaults, which tests/host/test_study_stats.py
checks every function against); the special functions (regularised incomplete gamma and beta) are the
continued fractions of Numerical Recipes (3rd ed., Sec. 6.2 and 6.4), good to ~1e-14 relative here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pneumarc.errors import PneumaError

EXACT_MAX_N = 50  # exact signed-rank distribution up to this many non-zero differences (no ties)
EXACT_TIES_MAX_N = 13  # with ties: every one of the 2^n sign patterns, up to this many


@dataclass(frozen=True)
class TestResult:
    """A test's statistic and two-sided p-value; ``n`` the samples it used, ``method`` how p was got."""

    statistic: float
    pvalue: float
    n: int
    method: str

    def to_dict(self) -> dict:
        return {"statistic": self.statistic, "p": self.pvalue, "n": self.n, "method": self.method}


def rankdata(x: ArrayLike) -> np.ndarray:
    """Ranks 1..n, ties at the average of the ranks they span."""
    a = np.asarray(x, dtype=float)
    order = np.argsort(a, kind="mergesort")
    sorted_a = a[order]
    ranks = np.empty(len(a))
    i = 0
    while i < len(a):
        j = i
        while j + 1 < len(a) and sorted_a[j + 1] == sorted_a[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def _tie_sizes(x: np.ndarray) -> np.ndarray:
    _, counts = np.unique(x, return_counts=True)
    return counts


def _finite(x: ArrayLike, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).ravel()
    if not np.all(np.isfinite(a)):
        raise PneumaError(f"{what}: NaN or infinite values")
    return a


# --- special functions --------------------------------------------------------------------
def _gammainc_q(a: float, x: float) -> float:
    """Q(a, x) = Γ(a, x) / Γ(a), the upper regularised incomplete gamma function."""
    if x <= 0:
        return 1.0
    lead = math.exp(-x + a * math.log(x) - math.lgamma(a))
    if x < a + 1:  # series for P
        term = total = 1.0 / a
        ap = a
        for _ in range(10_000):
            ap += 1
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-16:
                break
        return max(0.0, 1.0 - total * lead)
    # continued fraction for Q (modified Lentz)
    tiny = 1e-300
    b = x + 1 - a
    c = 1 / tiny
    d = 1 / b
    h = d
    for i in range(1, 10_000):
        an = -i * (i - a)
        b += 2
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1 / d
        delta = d * c
        h *= delta
        if abs(delta - 1) < 1e-16:
            break
    return lead * h


def _betacf(a: float, b: float, x: float) -> float:
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1, a - 1
    c, d = 1.0, 1 - qab * x / qap
    d = tiny if abs(d) < tiny else d
    d = 1 / d
    h = d
    for m in range(1, 10_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1 + aa * d
        d = tiny if abs(d) < tiny else d
        c = 1 + aa / c
        c = tiny if abs(c) < tiny else c
        d = 1 / d
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1 + aa * d
        d = tiny if abs(d) < tiny else d
        c = 1 + aa / c
        c = tiny if abs(c) < tiny else c
        d = 1 / d
        delta = d * c
        h *= delta
        if abs(delta - 1) < 1e-16:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """I_x(a, b), the regularised incomplete beta function."""
    if x <= 0:
        return 0.0
    if x >= 1:
        return 1.0
    lead = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1) / (a + b + 2):
        return lead * _betacf(a, b, x) / a
    return 1 - lead * _betacf(b, a, 1 - x) / b


def chi2_sf(x: float, df: int) -> float:
    """P(X >= x) for X chi-square with ``df`` degrees of freedom."""
    return _gammainc_q(df / 2, x / 2)


def t_sf_two_sided(t: float, df: int) -> float:
    """P(|T| >= |t|) for T Student's t with ``df`` degrees of freedom."""
    if not math.isfinite(t):
        return 0.0
    return _betainc(df / 2, 0.5, df / (df + t * t))


def norm_sf_two_sided(z: float) -> float:
    return math.erfc(abs(z) / math.sqrt(2))


# --- tests --------------------------------------------------------------------------------
def _signed_rank_counts(ranks2: np.ndarray) -> np.ndarray:
    """How many of the 2^n sign patterns give each value of 2·R+ (ranks doubled to integers)."""
    total = int(ranks2.sum())
    counts = np.zeros(total + 1, dtype=float)  # floats: 2^50 patterns fit exactly
    counts[0] = 1
    for r in ranks2.astype(int):
        counts[r:] = counts[r:] + counts[: total + 1 - r].copy()
    return counts


def wilcoxon(x: ArrayLike, y: ArrayLike | None = None) -> TestResult:
    """Two-sided Wilcoxon signed-rank test of x - y (or x) against 0, as the paper pairs trials
    (coupled vs sealed over matched trials; p_max 5 vs 10 psi within a topology).

    Differences of exactly 0 are dropped ("wilcox"), |d| ranked with ties at their average rank;
    the statistic is min(R+, R-). The p-value is exact (the distribution of R+ over the 2^n sign
    patterns) when n <= 50 and no |d| ties, or when n <= 13 (then with the tied ranks as they
    are); otherwise the normal approximation with the tie correction of the variance and no
    continuity correction. With 18 pairs all one way, the exact p is 2 / 2^18 = 7.6e-6, the
    paper's topology p."""
    d = _finite(x, "wilcoxon")
    if y is not None:
        other = _finite(y, "wilcoxon")
        if len(other) != len(d):
            raise PneumaError(f"wilcoxon: paired samples of {len(d)} and {len(other)} values")
        d = d - other
    d = d[d != 0]
    n = len(d)
    if n == 0:
        raise PneumaError("wilcoxon: every difference is 0: nothing to test")
    ranks = rankdata(np.abs(d))
    r_plus = float(ranks[d > 0].sum())
    r_minus = float(ranks[d < 0].sum())
    statistic = min(r_plus, r_minus)
    ties = _tie_sizes(np.abs(d))
    has_ties = bool(np.any(ties > 1))
    if (n <= EXACT_MAX_N and not has_ties) or n <= EXACT_TIES_MAX_N:
        counts = _signed_rank_counts(2 * ranks)
        probs = counts / counts.sum()
        obs = int(round(2 * r_plus))
        lower = float(probs[: obs + 1].sum())
        upper = float(probs[obs:].sum())
        return TestResult(statistic, min(1.0, 2 * min(lower, upper)), n, "exact")
    mean = n * (n + 1) / 4
    var = n * (n + 1) * (2 * n + 1) / 24 - float(np.sum(ties**3 - ties)) / 48
    z = (r_plus - mean) / math.sqrt(var)
    return TestResult(statistic, norm_sf_two_sided(z), n, "normal approximation (tie-corrected)")


def kruskal(*groups: ArrayLike) -> TestResult:
    """Kruskal-Wallis H test over two or more groups (the paper: waveforms within a topology): H on
    average ranks with the tie correction, p from the chi-square distribution with k - 1 degrees
    of freedom."""
    arrays = [_finite(g, "kruskal") for g in groups]
    if len(arrays) < 2:
        raise PneumaError(f"kruskal: needs at least 2 groups, got {len(arrays)}")
    if any(len(a) == 0 for a in arrays):
        raise PneumaError("kruskal: a group is empty")
    allv = np.concatenate(arrays)
    n = len(allv)
    ranks = rankdata(allv)
    h, start = 0.0, 0
    for a in arrays:
        r = ranks[start : start + len(a)]
        h += r.sum() ** 2 / len(a)
        start += len(a)
    h = 12 / (n * (n + 1)) * h - 3 * (n + 1)
    ties = _tie_sizes(allv)
    correction = 1 - float(np.sum(ties**3 - ties)) / (n**3 - n)
    if correction <= 0:
        raise PneumaError("kruskal: every value is the same")
    h = float(h) / correction
    return TestResult(h, chi2_sf(h, len(arrays) - 1), n, f"chi-square, {len(arrays) - 1} df")


def spearman(x: ArrayLike, y: ArrayLike) -> TestResult:
    """Spearman's rank correlation rho (the Pearson correlation of average ranks; the paper: r̄ and
    PR against NMSE) and its two-sided p from Student's t with n - 2 degrees of freedom,
    t = rho * sqrt((n - 2) / (1 - rho^2))."""
    a, b = _finite(x, "spearman"), _finite(y, "spearman")
    if len(a) != len(b):
        raise PneumaError(f"spearman: {len(a)} and {len(b)} values")
    n = len(a)
    if n < 3:
        raise PneumaError(f"spearman: needs at least 3 pairs, got {n}")
    ra, rb = rankdata(a), rankdata(b)
    ra -= ra.mean()
    rb -= rb.mean()
    denom = math.sqrt(float(ra @ ra) * float(rb @ rb))
    if denom == 0:
        raise PneumaError("spearman: one of the two is constant")
    rho = max(-1.0, min(1.0, float(ra @ rb) / denom))
    df = n - 2
    t = math.inf if abs(rho) == 1 else rho * math.sqrt(df / ((1 - rho) * (1 + rho)))
    return TestResult(rho, t_sf_two_sided(t, df), n, f"t, {df} df")


@dataclass(frozen=True)
class Summary:
    n: int
    median: float
    q1: float
    q3: float
    mean: float
    sd: float  # sample standard deviation (n - 1); NaN for one value

    def to_dict(self) -> dict:
        return {"n": self.n, "median": self.median, "q1": self.q1, "q3": self.q3, "mean": self.mean, "sd": self.sd}


def summary(values: Sequence[float] | np.ndarray) -> Summary | None:
    """Median, quartiles (linear interpolation, numpy's default), mean and sample SD (n - 1, the
    paper's "mean ± std") of the finite values; None when there are none."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return None
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    sd = float(np.std(a, ddof=1)) if len(a) > 1 else math.nan
    return Summary(len(a), float(med), float(q1), float(q3), float(a.mean()), sd)
