"""Folding a float readout into the firmware's integers (shared/readout_format.md §4) and the
no-overflow proof, against numbers worked out here from the spec page's formulas.

The float models are written by hand (means, scales, coefficients), so every expected centre,
weight, bias and shift below follows from §4 by arithmetic in the test; the proof's bounds are
checked by driving the bit-exact emulation (itself checked against the golden vectors) with the
very ADC inputs that attain them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneumarc.calibration import Calibration
from pneumarc.errors import PneumaError
from pneumarc.train import FloatModel, emulate_windows, quantise


def float_model(
    sensors: tuple[int, ...], lags: int, mean, scale, coef, intercept: float, source: str = "counts"
) -> FloatModel:
    """Features lag-major: index k*m + i."""
    return FloatModel(
        sensors,
        lags,
        0.01,
        source,
        np.asarray(mean, float),
        np.asarray(scale, float),
        np.asarray(coef, float),
        float(intercept),
    )


def test_the_folding_of_section_4_by_hand() -> None:
    # one sensor (P3), two lags: mu = (1000.4, 1000.6) counts, sigma = (200, 250), beta = (0.5, -0.25) deg,
    # beta0 = 10 deg. W/2^s in mdeg per count: 1000 * 0.5 / 200 = 2.5 and 1000 * -0.25 / 250 = -1.
    # The largest |W| is 2.5 * 2^s <= 32767: s = 13 (2.5 * 8192 = 20480; s = 14 gives 40960).
    # centre = round(mean(1000.4, 1000.6)) = 1001; bias = 1000 * 2^13 * (10 + 0.5 (1001 - 1000.4) / 200
    # - 0.25 (1001 - 1000.6) / 250) = 8192 * (10000 + 1.5 - 0.4) mdeg = 81929011.2 -> 81929011
    q = quantise(float_model((2,), 2, [1000.4, 1000.6], [200, 250], [0.5, -0.25], 10.0))
    m = q.model
    assert (m.sensors, m.lags, m.centres, m.shift) == ((2,), 2, (1001,), 13)
    assert m.weights == ((20480, -8192),)
    assert m.bias == 81929011
    assert q.shift_limit_weights == 13 and q.max_abs_weight == 20480 and q.weights_saturated == 0


def test_the_shift_is_the_largest_whose_weights_fit_int16() -> None:
    # |w| = 1 mdeg per count exactly: 2^15 = 32768 does not fit int16, 2^14 does
    q = quantise(float_model((0,), 1, [0.0], [1000.0], [1.0], 0.0))
    assert q.model.shift == 14 and q.model.weights == ((16384,),)
    # half a rounding unit under: 32767.4 rounds to 32767 and fits at 2^15
    q = quantise(float_model((0,), 1, [0.0], [1000.0], [32767.4 / 32768], 0.0))
    assert q.model.shift == 15 and q.model.weights == ((32767,),)
    # tiny weights: the format's largest shift, 30
    q = quantise(float_model((0,), 1, [0.0], [1e9], [1e-3], 0.0))
    assert q.model.shift == 30 and q.shift_limit_weights > 30
    # a bias that would pass 2^46 at the weights' shift lowers the shift: 1e9 deg = 1e12 mdeg needs 2^s < 70.4
    q = quantise(float_model((0,), 1, [0.0], [1e9], [1e-3], 1e9))
    assert q.model.shift == 6 and abs(q.model.bias) < 2**46


def test_negative_and_half_up_rounding() -> None:
    # w = -2.5 mdeg per count, forced to shift 0, rounds half up to -2; +2.5 rounds to 3
    q = quantise(float_model((1,), 1, [0.0], [400.0], [-1.0], 0.0), shift=0)
    assert q.model.weights == ((-2,),) and q.model.shift == 0  # floor(-2.5 + 0.5) = -2
    q = quantise(float_model((1,), 1, [0.0], [400.0], [1.0], 0.0), shift=0)
    assert q.model.weights == ((3,),)  # floor(2.5 + 0.5) = 3


def test_fixed_matches_float_within_the_rounding_bound() -> None:
    """|θ̂_fixed − 1000 θ̂_float| <= (0.5 Σ|d| + 0.5) / 2^s + 0.5 mdeg: each weight and the bias are
    rounded by at most half a unit of 2^-s mdeg, and the final shift rounds by at most half a mdeg."""
    rng = np.random.default_rng(3)
    m, lags = 3, 20
    mean = rng.uniform(3000, 5000, m * lags)
    scale = rng.uniform(100, 900, m * lags)
    coef = rng.normal(0, 5, m * lags)
    model = float_model((0, 2, 4), lags, mean, scale, coef, 12.3)
    q = quantise(model)
    counts = rng.integers(0, 9000, size=(500, m, lags))
    fixed = emulate_windows(q.model, counts).theta_mdeg.astype(float)
    features = counts.transpose(0, 2, 1).reshape(500, lags * m).astype(float)  # lag-major
    exact = 1000 * model.predict(features)
    d = np.abs(counts - np.array(q.model.centres)[None, :, None]).sum(axis=(1, 2))
    bound = (0.5 * d + 0.5) / 2**q.model.shift + 0.5 + 1e-6
    assert np.all(np.abs(fixed - exact) <= bound)
    assert np.max(np.abs(fixed - exact)) > 0.3, "the comparison sees the rounding"


def test_the_proof_bounds_are_attained_by_some_adc_input() -> None:
    rng = np.random.default_rng(11)
    m, lags = 5, 20
    model = float_model(
        (0, 1, 2, 3, 4),
        lags,
        rng.uniform(2000, 9000, m * lags),
        rng.uniform(50, 500, m * lags),
        rng.normal(0, 20, m * lags),
        -4.0,
    )
    q = quantise(model)
    p, fm = q.proof, q.model
    w = fm.weight_array()
    # the input that maximises acc: 32767 counts wherever W > 0, 0 (or any negative count) wherever W < 0
    high = np.where(w > 0, 32767, -32768)[None]
    low = np.where(w > 0, -1, 32767)[None]
    d_high = np.where(w > 0, 32767, 0) - np.array(fm.centres)[:, None]
    d_low = np.where(w > 0, 0, 32767) - np.array(fm.centres)[:, None]
    assert p.acc_max == int((w * d_high).sum()) and p.acc_min == int((w * d_low).sum())
    assert int(emulate_windows(fm, high).theta_mdeg[0]) == p.theta_max_mdeg
    assert int(emulate_windows(fm, low).theta_mdeg[0]) == p.theta_min_mdeg
    # any other input stays inside
    others = emulate_windows(fm, rng.integers(-32768, 32768, size=(2000, m, lags))).theta_mdeg
    assert p.theta_min_mdeg <= others.min() and others.max() <= p.theta_max_mdeg
    assert p.holds and not p.can_saturate
    assert p.acc_bound_any_weights == 100 * 32768 * 32767 == 107_370_905_600  # shared/readout_format.md §2
    assert p.acc_headroom_bits == pytest.approx(math.log2(2**39 / max(-p.acc_min, p.acc_max)))


def test_a_model_that_can_saturate_says_so() -> None:
    # 30 deg per count per term (30,000 mdeg: int16 at shift 0) over 100 terms: θ̂ can reach 1e8 deg
    model = float_model((0, 1, 2, 3, 4), 20, np.full(100, 100.0), np.full(100, 1.0), np.full(100, 30.0), 0.0)
    q = quantise(model)
    assert q.model.shift == 0 and q.proof.can_saturate and q.proof.holds
    assert q.proof.theta_max_mdeg > 2**31 - 1
    assert "can saturate" in q.proof.lines()[2]


def test_a_weight_beyond_int16_at_shift_0_is_a_one_line_error_naming_it() -> None:
    # W = 1000 * 50 / 1 = 50,000 mdeg per count on P2 lag 1 (feature k*m + i = 1*2 + 0 with sensors P2, P4):
    # too big for int16 at shift 0; at shift -1 it is 25,000: the largest safe scaling is shift -1
    coef = [0.001, 0.001, 50.0, 0.001]
    model = float_model((1, 3), 2, [0.0] * 4, [1.0] * 4, coef, 0.0)
    with pytest.raises(PneumaError) as e:
        quantise(model)
    msg = str(e.value)
    assert "\n" not in msg
    assert "W[P2][lag 1]" in msg and "largest safe scaling is shift -1" in msg and "minimum of 0" in msg


def test_a_psi_model_needs_a_calibration() -> None:
    model = float_model((0, 4), 1, [2.0, 3.0], [0.5, 0.25], [1.0, -2.0], 5.0, source="psi")
    with pytest.raises(PneumaError, match="reads pressures"):
        quantise(model)
    # psi = gain (counts - offset): mu_counts = offset + mu / gain, sigma_counts = sigma / gain (§4)
    cal = Calibration.nominal(0)  # offset 2666.67 counts, gain 1.40625e-3 psi per count
    q = quantise(model, cal)
    gain, offset = 1.40625e-3, 0.5 / (6.144 / 32768)
    assert q.model.centres == (round(offset + 2.0 / gain), round(offset + 3.0 / gain))
    w_mdeg = [1000 * 1.0 / (0.5 / gain), 1000 * -2.0 / (0.25 / gain)]  # 2.8125 and -11.25 mdeg per count
    s = q.model.shift
    assert 32767 / 2 < max(abs(w) for w in w_mdeg) * 2**s <= 32767
    assert q.model.weights == ((math.floor(w_mdeg[0] * 2**s + 0.5),), (math.floor(w_mdeg[1] * 2**s + 0.5),))
    assert "calibration" in q.counts_per


# --- error-feedback rounding (shared/readout_format.md §4) ------------------------------------------


def _resolve_rest(target: np.ndarray, z: np.ndarray) -> np.ndarray:
    """An independent error-feedback rounding: round value j, then re-fit the values after it by
    least squares on the samples z so that z @ values stays as close as it can to z @ target."""
    values = np.array(target, dtype=float)
    out = np.zeros(len(values), dtype=np.int64)
    for j in range(len(values)):
        out[j] = math.floor(values[j] + 0.5)
        if j + 1 < len(values):
            residual = z @ target - z[:, : j + 1] @ out[: j + 1]
            values[j + 1 :] = np.linalg.lstsq(z[:, j + 1 :], residual, rcond=None)[0]
    return out


def test_error_feedback_moves_a_rounding_error_onto_an_identical_lag() -> None:
    # one sensor, two lags, held samples (d(t) = d(t - 1) always, d = +-1000 counts about the centre),
    # w = 0.6 mdeg per count on both, shift forced to 0. Nearest: 1 and 1, so theta-hat is off by
    # 0.8 * 1000 = 800 mdeg. Error feedback: lag 0 rounds to 1 (error -0.4), lag 1 takes 0.6 - 0.4 = 0.2
    # and rounds to 0: the sum is 1 against 1.2, off by 0.2 * 1000 = 200 mdeg; the bias stays 0.
    model = float_model((0,), 2, [5000.0, 5000.0], [1000.0, 1000.0], [0.6, 0.6], 0.0)
    windows = np.array([[[6000, 6000]], [[4000, 4000]]] * 10)
    q = quantise(model, shift=0, windows=[windows])
    assert q.scheme == "error-feedback" and q.model.weights == ((1, 0),) and q.model.bias == 0
    assert quantise(model, shift=0).model.weights == ((1, 1),) and quantise(model, shift=0).scheme == "nearest"
    theta = emulate_windows(q.model, windows).theta_mdeg
    assert set(np.abs(theta - 1.2 * (windows[:, 0, 0] - 5000)).tolist()) == {200.0}


def test_error_feedback_matches_an_independent_least_squares_refit() -> None:
    g = np.random.default_rng(5)
    n, lags = 400, 6
    base = np.cumsum(g.normal(0, 30, size=n + lags))  # a random walk: neighbouring lags nearly collinear
    counts = np.round(8000 + base + g.normal(0, 2, size=n + lags))
    windows = np.stack([counts[j + lags - 1 - np.arange(lags)] for j in range(n)])[:, None, :]  # (n, 1, L)
    mean = np.full(lags, counts.mean())
    model = float_model((3,), lags, mean, np.full(lags, 50.0), g.normal(0, 2, size=lags), 7.0)
    q = quantise(model, windows=[windows], shift=4)
    # the same folding of §4 (centre, W/2^s and bias in mdeg), then the independent rounding
    centre = math.floor(mean[0] + 0.5)
    target = np.append(
        1000 * model.coef / 50.0 * 2**4, 1000 * 2**4 * (7.0 + float(np.sum(model.coef * (centre - mean) / 50.0)))
    )
    z = np.hstack([windows[:, 0, :] - centre, np.ones((n, 1))])
    want = _resolve_rest(target, z)
    assert q.model.centres == (centre,)
    assert list(q.model.weights[0]) == want[:-1].tolist() and q.model.bias == want[-1]
    # and it is better on the samples than rounding each value on its own
    err_fb = z @ (np.append(q.model.weights[0], q.model.bias) - target)
    err_nearest = z @ (np.floor(target + 0.5) - target)
    assert np.sqrt(np.mean(err_fb**2)) < 0.2 * np.sqrt(np.mean(err_nearest**2))


def test_error_feedback_needs_samples_and_a_known_scheme() -> None:
    model = float_model((0,), 1, [0.0], [1000.0], [1.0], 0.0)
    with pytest.raises(PneumaError, match="needs the training samples"):
        quantise(model, scheme="error-feedback")
    with pytest.raises(PneumaError, match="scheme 'best'"):
        quantise(model, scheme="best")
