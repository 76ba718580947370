"""The study's metrics (pneumarc.study.metrics) against implementations written here and cases
whose answers follow from the definitions (the paper's Eqs. 8-12).

- NMSE (Eq. 8) by its formula; the test mean is the test set's own.
- MC (Eq. 9) on the analytic case of a tapped delay line: a state that holds the input at lags
  0..N-1 recovers u(t-k) exactly for k < N and not at all beyond (white noise), so MC = N - 1
  (up to the ridge's shrinkage and chance R² on the delays it cannot recover); with three inputs
  and one delayed copy of each, R̄²(k) is 1/3 at three delays, MC = 1. And against a loop of
  scikit-learn fits, one per delay and input, scored by sklearn's r2_score.
- CCC (Eq. 11) with population moments (the convention the module states): by its formula with
  numpy's biased covariance, and on x vs x + c, x vs a·x, x vs -x.
- PR (Eq. 12) from the singular values of the centred data; 1 for one mode, m for m equal
  independent ones.
- Sensitivity: numpy.polyfit of each pouch on θ.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest
from sklearn.linear_model import Ridge
from sklearn.metrics import r2_score
from sklearn.preprocessing import StandardScaler

from pneumarc.errors import PneumaError
from pneumarc.study import metrics as M
from pneumarc.study.per_trial import analyse_trial
from pneumarc.train.synthetic import synthetic_trial


def test_nmse_is_equation_8() -> None:
    rng = np.random.default_rng(1)
    theta = rng.normal(5, 2, 500)
    hat = theta + rng.normal(0, 0.5, 500)
    want = sum((a - b) ** 2 for a, b in zip(theta, hat, strict=True)) / sum((a - theta.mean()) ** 2 for a in theta)
    assert M.nmse(theta, hat) == pytest.approx(want, rel=1e-12)
    assert M.nmse(theta, np.full(500, theta.mean())) == pytest.approx(1.0, rel=1e-12)  # "predicting the mean"


def tdl_state(u: np.ndarray, lags: list[int]) -> np.ndarray:
    """Columns u[t - lag] (zeros before the start)."""
    out = np.zeros((len(u), len(lags)))
    for j, lag in enumerate(lags):
        out[lag:, j] = u[: len(u) - lag]
    return out


def test_memory_capacity_of_a_tapped_delay_line() -> None:
    rng = np.random.default_rng(2)
    u = rng.standard_normal(20_000)
    state = tdl_state(u, [0, 1, 2, 3, 4])  # five "pouches" holding u(t) .. u(t-4)
    r2 = M.delay_r2(state, u[:, None], delays=40)
    assert r2.shape == (40, 1)
    assert np.all(r2[:4, 0] > 1 - 1e-4), "u(t-1) .. u(t-4) are in the state"
    assert np.all(np.abs(r2[4:, 0]) < 3e-3), "u(t-5) on is independent of the state"
    assert M.memory_capacity(state, u[:, None]) == pytest.approx(4.0, abs=0.03)


def test_memory_capacity_averages_over_the_inputs() -> None:
    rng = np.random.default_rng(3)
    u = rng.standard_normal((20_000, 3))
    state = np.column_stack(
        [
            tdl_state(u[:, 0], [1])[:, 0],
            tdl_state(u[:, 1], [2])[:, 0],
            tdl_state(u[:, 2], [3])[:, 0],
            rng.standard_normal((20_000, 2)),
        ]
    )
    r2 = M.delay_r2(state, u, delays=40)
    for k, j in ((1, 0), (2, 1), (3, 2)):
        assert r2[k - 1, j] > 1 - 1e-4
    mean = r2.mean(axis=1)
    assert mean[:3] == pytest.approx([1 / 3] * 3, abs=1e-3)
    assert M.memory_capacity(state, u) == pytest.approx(1.0, abs=0.03)


def test_memory_capacity_against_one_sklearn_fit_per_delay_and_input() -> None:
    rng = np.random.default_rng(4)
    n, delays = 3000, 12
    t = np.arange(n)
    u = np.column_stack([np.sin(2 * np.pi * t / 300 + ph) for ph in (0, 2.1, 4.2)]) + 0.05 * rng.standard_normal((n, 3))
    mix = rng.normal(size=(3, 5))
    state = np.empty((n, 5))
    s = np.zeros(5)
    for i in range(n):  # a leaky reservoir of the three inputs
        s = 0.9 * s + 0.1 * (u[i] @ mix) + 0.01 * rng.standard_normal(5)
        state[i] = s
    rows = np.arange(delays, n)
    n_train = len(rows) * 7 // 10
    want = np.empty((delays, 3))
    for k in range(1, delays + 1):
        for j in range(3):
            x, y = state[rows], u[rows - k, j]
            scaler = StandardScaler().fit(x[:n_train])
            ridge = Ridge(alpha=0.01).fit(scaler.transform(x[:n_train]), y[:n_train])
            want[k - 1, j] = r2_score(y[n_train:], ridge.predict(scaler.transform(x[n_train:])))
    got = M.delay_r2(state, u, delays=delays)
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert M.memory_from_r2(got) == pytest.approx(sum(max(0.0, w) for w in want.mean(axis=1)), abs=1e-9)


def ref_ccc(x: np.ndarray) -> float:
    vals = []
    for i, j in combinations(range(x.shape[1]), 2):
        c = np.cov(x[:, i], x[:, j], bias=True)  # population moments
        vals.append(2 * c[0, 1] / (c[0, 0] + c[1, 1] + (x[:, i].mean() - x[:, j].mean()) ** 2))
    return float(np.mean(vals))


@pytest.mark.parametrize("seed", [5, 6, 7])
def test_ccc_against_its_formula(seed: int) -> None:
    rng = np.random.default_rng(seed)
    latent = rng.standard_normal((800, 2)).cumsum(axis=0)
    x = latent @ rng.normal(size=(2, 5)) + rng.uniform(-3, 3, 5) + 0.3 * rng.standard_normal((800, 5))
    assert M.mean_ccc(x) == pytest.approx(ref_ccc(x), abs=1e-12)


def test_ccc_cases_from_the_definition() -> None:
    x = np.sin(np.linspace(0, 20, 1000))
    var = np.var(x)
    assert M.ccc(x, x) == pytest.approx(1.0)
    assert M.ccc(x - x.mean(), x.mean() - x) == pytest.approx(-1.0)  # mirror images about a common mean
    assert M.ccc(x, x + 0.5) == pytest.approx(2 * var / (2 * var + 0.25))  # an offset: correlated, not concordant
    assert M.ccc(x, 3 * x) == pytest.approx(2 * 3 * var / (var + 9 * var + (2 * x.mean()) ** 2))
    sig = np.column_stack([x, x, x + 1.0])  # pairs: 1, c, c
    c = 2 * var / (2 * var + 1.0)
    assert M.mean_ccc(sig) == pytest.approx((1 + 2 * c) / 3)


def test_participation_ratio() -> None:
    rng = np.random.default_rng(8)
    x = rng.standard_normal((5000, 5)) @ np.diag([3, 1, 1, 0.5, 0.1]) + 7
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    assert M.participation_ratio(x) == pytest.approx(np.sum(s**2) ** 2 / np.sum(s**4), rel=1e-10)
    one_mode = np.outer(np.sin(np.linspace(0, 9, 400)), [1, 2, 3, -1, 0.5])
    assert M.participation_ratio(one_mode) == pytest.approx(1.0, abs=1e-9)
    equal = np.linalg.qr(rng.standard_normal((400, 5)))[0]  # five orthonormal, zero-mean-ish columns
    equal -= equal.mean(axis=0)
    equal = np.linalg.qr(equal)[0]
    assert M.participation_ratio(equal) == pytest.approx(5.0, rel=1e-6)


def test_sensitivity_pouch_spread_and_bending_variability() -> None:
    rng = np.random.default_rng(9)
    theta = 5 + 3 * np.sin(np.linspace(0, 30, 2000))
    slopes = np.array([0.004, -0.006, 0.002, 0.01, -0.001])
    x = 1.5 + theta[:, None] * slopes + 0.001 * rng.standard_normal((2000, 5))
    want = np.mean([abs(np.polyfit(theta, x[:, i], 1)[0]) for i in range(5)])
    assert M.mean_sensitivity(x, theta) == pytest.approx(want, rel=1e-9)
    assert M.mean_sensitivity(x, theta) == pytest.approx(np.mean(np.abs(slopes)), rel=0.02)
    assert M.mean_pouch_std(x) == pytest.approx(np.mean([np.sqrt(np.mean((c - c.mean()) ** 2)) for c in x.T]))
    assert M.bending_variability(np.r_[theta, np.nan]) == pytest.approx(np.sqrt(np.mean((theta - theta.mean()) ** 2)))


def test_the_study_takes_r_bar_and_pc1_over_the_rows_between_the_margins() -> None:
    # The rows whose time since the first row is within [10 s, last - 10 s] (the paper drops the
    # first and last 10 s), r̄ by numpy's corrcoef and PC1 by numpy's covariance: written here.
    trial = synthetic_trial("margins", 40.0, 5)
    result = analyse_trial(trial)
    rel = trial.ticks["t_s"] - trial.ticks["t_s"][0]
    psi = trial.pressures_psi()[(rel >= 10.0) & (rel <= rel[-1] - 10.0)]
    assert len(psi) > 1500  # 20 s at 100 Hz
    r = np.corrcoef(psi, rowvar=False)
    assert result.r_bar == pytest.approx(np.mean([r[i, j] for i, j in combinations(range(5), 2)]), abs=1e-12)
    lam = np.linalg.eigvalsh(np.cov(psi, rowvar=False))
    assert result.pc1 == pytest.approx(lam[-1] / lam.sum(), abs=1e-12)


def test_bad_signals_are_one_line_errors() -> None:
    with pytest.raises(PneumaError, match="NaN"):
        M.mean_ccc(np.array([[1.0, 2.0], [np.nan, 1.0], [2.0, 3.0]]))
    with pytest.raises(PneumaError, match="θ does not change"):
        M.mean_sensitivity(np.random.default_rng(0).standard_normal((10, 3)), np.ones(10))
    with pytest.raises(PneumaError, match="too few"):
        M.delay_r2(np.ones((20, 2)), np.ones((20, 1)), delays=40)
