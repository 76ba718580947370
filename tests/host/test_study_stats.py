"""The study's statistics (pneumarc.study.stats) against scipy.stats on the same numbers, and
the p-values the paper's counts imply by hand.

pneumarc.study.stats is written out (no scipy); scipy's defaults are the conventions it follows:
wilcoxon (zero_method "wilcox", exact when n <= 50 without ties, exact over sign patterns up to 13
with ties, else the normal approximation without continuity correction), kruskal, spearmanr.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats as st

from pneumarc.errors import PneumaError
from pneumarc.study import stats as S

CASES = [(1, 5, 0.3), (2, 9, 0.5), (3, 13, 0.0), (4, 18, 1.0), (5, 30, 0.2), (6, 50, 0.4), (7, 51, 0.1), (8, 120, 0.05)]


@pytest.mark.parametrize(("seed", "n", "shift"), CASES)
def test_wilcoxon_matches_scipy(seed: int, n: int, shift: float) -> None:
    rng = np.random.default_rng(seed)
    x, y = rng.normal(shift, 1, n), rng.normal(0, 1, n)
    ours, theirs = S.wilcoxon(x, y), st.wilcoxon(x, y)
    assert ours.statistic == pytest.approx(theirs.statistic, abs=1e-12)
    assert ours.pvalue == pytest.approx(theirs.pvalue, rel=1e-9, abs=1e-15)
    assert ours.method.startswith("exact") == (n <= 50)


@pytest.mark.parametrize(("seed", "n", "digits"), [(10, 8, 0), (11, 12, 1), (12, 13, 0), (13, 25, 1), (14, 60, 0)])
def test_wilcoxon_with_ties_and_zeros_matches_scipy(seed: int, n: int, digits: int) -> None:
    rng = np.random.default_rng(seed)
    d = np.round(rng.normal(0.4, 2, n), digits)  # rounding makes ties and zeros
    assert np.any(d == 0) or len(np.unique(np.abs(d))) < n
    ours, theirs = S.wilcoxon(d), st.wilcoxon(d)
    assert ours.statistic == pytest.approx(theirs.statistic, abs=1e-12)
    assert ours.pvalue == pytest.approx(theirs.pvalue, rel=1e-9)
    assert ours.n == int(np.sum(d != 0))


def test_wilcoxon_p_of_pairs_all_one_way_is_two_over_two_to_the_n() -> None:
    # the paper's topology test: 18 matched pairs, sealed better in every one -> p = 2 / 2^18 = 7.6e-6
    assert S.wilcoxon(np.arange(1.0, 19.0)).pvalue == pytest.approx(2 / 2**18, rel=1e-12)
    assert f"{S.wilcoxon(-np.arange(1.0, 19.0)).pvalue:.1e}" == "7.6e-06"
    # its p_max test of bending variability, coupled: 9 pairs all one way -> 2 / 512 = 0.0039 ("p = 0.004")
    assert round(S.wilcoxon(np.linspace(0.1, 2.0, 9)).pvalue, 3) == 0.004


@pytest.mark.parametrize("seed", [20, 21, 22])
def test_kruskal_matches_scipy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    groups = [rng.normal(0, 1, 6), rng.normal(0.5, 1, 6), rng.normal(1, 1, 5)]
    tied = [np.round(g, 0) for g in groups]
    for gs in (groups, tied, groups[:2]):
        ours, theirs = S.kruskal(*gs), st.kruskal(*gs)
        assert ours.statistic == pytest.approx(theirs.statistic, rel=1e-12)
        assert ours.pvalue == pytest.approx(theirs.pvalue, rel=1e-10)


@pytest.mark.parametrize(("seed", "n"), [(30, 5), (31, 18), (32, 36), (33, 200)])
def test_spearman_matches_scipy(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=n)
    y = 0.6 * x + rng.normal(size=n)
    for a, b in ((x, y), (np.round(x, 0), np.round(y, 0))):
        ours, theirs = S.spearman(a, b), st.spearmanr(a, b)
        assert ours.statistic == pytest.approx(theirs.statistic, abs=1e-12)
        assert ours.pvalue == pytest.approx(theirs.pvalue, rel=1e-9)


def test_spearman_p_for_the_papers_rho() -> None:
    # rho = 0.819 over 36 trials: the paper prints p = 1.0e-9; rho = -0.772: p = 3.5e-8
    t = 0.819 * np.sqrt(34 / (1 - 0.819**2))
    assert S.t_sf_two_sided(t, 34) == pytest.approx(st.t.sf(t, 34) * 2, rel=1e-10)
    assert f"{S.t_sf_two_sided(t, 34):.1e}" == "1.0e-09"
    t = -0.772 * np.sqrt(34 / (1 - 0.772**2))
    assert f"{S.t_sf_two_sided(t, 34):.1e}" == "3.5e-08"


@pytest.mark.parametrize("df", [1, 2, 3, 5, 17, 40])
def test_special_functions_match_scipy(df: int) -> None:
    for x in (0.01, 0.5, 2.0, 7.5, 30.0, 90.0):
        assert S.chi2_sf(x, df) == pytest.approx(st.chi2.sf(x, df), rel=1e-10, abs=1e-300)
        assert S.t_sf_two_sided(x, df) == pytest.approx(2 * st.t.sf(x, df), rel=1e-10, abs=1e-300)


def test_summary_is_numpy_s() -> None:
    v = [0.3, 0.1, 0.9, 0.4, np.nan, 0.2]
    s = S.summary(v)
    finite = np.array([0.3, 0.1, 0.9, 0.4, 0.2])
    assert (s.n, s.median, s.mean) == (5, 0.3, pytest.approx(finite.mean()))
    assert (s.q1, s.q3) == (pytest.approx(0.2), pytest.approx(0.4))
    assert s.sd == pytest.approx(np.std(finite, ddof=1))
    assert S.summary([np.nan]) is None


def test_what_cannot_be_tested_is_a_one_line_error() -> None:
    with pytest.raises(PneumaError, match="every difference is 0"):
        S.wilcoxon([1.0, 2.0], [1.0, 2.0])
    with pytest.raises(PneumaError, match="at least 2 groups"):
        S.kruskal([1.0, 2.0])
    with pytest.raises(PneumaError, match="constant"):
        S.spearman([1.0, 1.0, 1.0], [1.0, 2.0, 3.0])
    with pytest.raises(PneumaError, match="paired samples"):
        S.wilcoxon([1.0, 2.0], [1.0])
