"""Folding a float readout into the firmware's integers, with the proof that nothing overflows
(``shared/readout_format.md`` §2, §4): :func:`quantise`, :class:`OverflowProof`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from pneumarc.calibration import Calibration
from pneumarc.errors import PneumaError
from pneumarc.train.fixed import (
    ACC_LIMIT,
    BIAS_LIMIT,
    COUNT_MAX,
    INT16_MAX,
    INT32_MAX,
    INT32_MIN,
    MAX_SHIFT,
    FixedModel,
)
from pneumarc.train.ridge import FloatModel

MDEG_PER_DEG = 1000
ROUND_LIMIT = 1 << 62  # readoutRoundShiftPortable's precondition |y| < 2^62


def round_half_up(x: np.ndarray) -> np.ndarray:
    """floor(x + 1/2), as int64 (callers keep |x| far below 2^53)."""
    return np.floor(np.asarray(x, dtype=float) + 0.5).astype(np.int64)


def _bits(limit: int, bound: int) -> float:
    return math.inf if bound == 0 else math.log2(limit / bound)


@dataclass(frozen=True)
class OverflowProof:
    """Bounds over every input the ADCs can produce, beside the limits they must stay under."""

    acc_min: int
    acc_max: int
    acc_limit: int  # 2^39: |acc| < acc_limit is what the 40-bit AVR accumulator holds
    acc_headroom_bits: float
    acc_bound_any_weights: int  # m·L·32768·32767: the format's own bound, whatever the weights
    y_min: int
    y_max: int
    y_headroom_bits: float  # against 2^62, the rounding step's precondition (int64 with 1 bit spare)
    theta_min_mdeg: int
    theta_max_mdeg: int
    theta_headroom_bits: float  # against int32
    can_saturate: bool  # some ADC input drives θ̂ past int32 (the firmware clips and flags it)

    @property
    def holds(self) -> bool:
        """True when no intermediate can overflow for any ADC input (saturation is reported apart)."""
        return max(-self.acc_min, self.acc_max) < self.acc_limit and max(-self.y_min, self.y_max) < ROUND_LIMIT

    def lines(self) -> list[str]:
        """The proof in a few lines of text (for the CLI and the header's comments)."""
        acc = max(-self.acc_min, self.acc_max)
        sat = (
            "can saturate: some ADC input drives it past int32; the firmware clips and flags it"
            if self.can_saturate
            else f"cannot saturate: {self.theta_headroom_bits:.1f} bits below int32"
        )
        return [
            f"accumulator: |acc| <= {acc:,} for every ADC input, under 2^39 = {ACC_LIMIT:,} "
            f"(AVR 40-bit register) by {self.acc_headroom_bits:.1f} bits "
            f"(any int16 weights: {self.acc_bound_any_weights:,})",
            f"acc + bias: {self.y_min:,} .. {self.y_max:,}, under 2^62 by {self.y_headroom_bits:.1f} bits",
            f"theta-hat: {self.theta_min_mdeg:,} .. {self.theta_max_mdeg:,} mdeg over all ADC inputs; {sat}",
        ]


@dataclass(frozen=True)
class Quantised:
    """A fixed-point model, how it was obtained, and its proof."""

    model: FixedModel
    shift_limit_weights: int  # the largest shift at which every weight fits int16 (may exceed 30)
    max_abs_weight: int
    weights_saturated: int  # nearest: always 0 (the shift fits them all); error-feedback: clamped to ±32767
    centres_clamped: int
    proof: OverflowProof
    counts_per: str  # "counts" or the calibration that converted psi
    scheme: str = "nearest"  # SCHEMES: how the integers were chosen
    train_rms_mdeg: float | None = None  # error-feedback: rms of fixed − float on the training samples

    def summary(self) -> dict:
        d = asdict(self)
        d["model"] = {
            "sensors": list(self.model.sensors),
            "lags": self.model.lags,
            "centres": list(self.model.centres),
            "weights": [list(r) for r in self.model.weights],
            "bias": self.model.bias,
            "shift": self.model.shift,
            "hash": f"0x{self.model.hash:08X}",
        }
        d["proof"] = {**asdict(self.proof), "holds": self.proof.holds}
        for k, v in d["proof"].items():
            if isinstance(v, float) and math.isinf(v):
                d["proof"][k] = None  # JSON: no bound to speak of (all-zero weights)
        return d


def counts_domain(model: FloatModel, calibration: Calibration | None) -> tuple[np.ndarray, np.ndarray, str]:
    """(μ, σ) of every feature in counts, lag-major like ``model.mean``, and what they come from."""
    if model.input == "counts":
        return model.mean, model.scale, "counts"
    if model.input != "psi":
        raise PneumaError(f"model input {model.input!r}: expected counts or psi")
    if calibration is None:
        raise PneumaError(
            "this model reads pressures (psi), not the ADC counts the firmware reads: it can be "
            "quantised only with a counts -> psi calibration (--calibration nominal, or trial when "
            "the trial's metadata has per-pouch offsets and gains)"
        )
    offset = np.asarray(calibration.sensor_offset_counts, dtype=float)[list(model.sensors)]
    gain = np.asarray(calibration.sensor_gain_psi_per_count, dtype=float)[list(model.sensors)]
    if np.any(~np.isfinite(gain)) or np.any(gain <= 0) or np.any(~np.isfinite(offset)):
        raise PneumaError("calibration: every gain must be finite and > 0, every offset finite")
    offset_f, gain_f = np.tile(offset, model.lags), np.tile(gain, model.lags)  # lag-major, like the features
    return offset_f + model.mean / gain_f, model.scale / gain_f, f"psi through calibration: {calibration.source}"


def _prove(model: FixedModel) -> OverflowProof:
    w = [[int(v) for v in row] for row in model.weights]
    acc_min = acc_max = 0
    for i, row in enumerate(w):
        lo, hi = -model.centres[i], COUNT_MAX - model.centres[i]  # d_i's range over every ADC count
        for v in row:
            acc_min += min(v * lo, v * hi)
            acc_max += max(v * lo, v * hi)
    y_min, y_max = acc_min + model.bias, acc_max + model.bias
    half = (1 << (model.shift - 1)) if model.shift else 0
    t_min, t_max = (y_min + half) >> model.shift, (y_max + half) >> model.shift  # θ̂ is monotone in y
    acc = max(-acc_min, acc_max)
    y = max(-y_min, y_max)
    theta = max(-t_min, t_max)
    return OverflowProof(
        acc_min,
        acc_max,
        ACC_LIMIT,
        _bits(ACC_LIMIT, acc),
        model.m * model.lags * 32768 * 32767,
        y_min,
        y_max,
        _bits(ROUND_LIMIT, y),
        t_min,
        t_max,
        _bits(INT32_MAX, theta),
        t_min < INT32_MIN or t_max > INT32_MAX,
    )


def _feature_name(sensors: Sequence[int], i: int, k: int) -> str:
    return f"W[P{sensors[i] + 1}][lag {k}]"


SCHEMES = ("error-feedback", "nearest")
DAMPING = 1e-10  # added to the unit diagonal of the normalised second moments before inverting them


def second_moments(model_centres: Sequence[int], windows: Iterable[np.ndarray]) -> tuple[np.ndarray, int]:
    """(Σ z zᵀ, n) over count windows (n, m, L) with z = [d_00, d_01, .., d_(m-1)(L-1), 1]:
    d = clamp(counts, 0, 32767) − centre, in the firmware's W[i][k] order, and a constant for the bias."""
    centres = np.asarray(model_centres, dtype=float)
    total, n = None, 0
    for w in windows:
        w = np.asarray(w)
        d = np.clip(w, 0, COUNT_MAX).astype(float).reshape(len(w), -1)  # (n, m·L), sensor-major
        d -= np.repeat(centres, w.shape[2])[None, :]
        if total is None:
            total = np.zeros((d.shape[1] + 1, d.shape[1] + 1))
        total[:-1, :-1] += d.T @ d
        sums = d.sum(axis=0)
        total[:-1, -1] += sums
        total[-1, :-1] += sums
        total[-1, -1] += len(d)
        n += len(d)
    if total is None or n == 0:
        raise PneumaError("error-feedback rounding needs training samples: none given")
    return total, n


def _error_feedback(target: np.ndarray, moments: np.ndarray) -> tuple[np.ndarray, int]:
    """Integers q near ``target`` (the weights then the bias, in the units of the header) that keep
    (q − target)ᵀ M (q − target) small for the second moments M of the training inputs: each
    value is rounded in turn and its error is moved onto the ones not yet rounded, optimally for M
    (OPTQ, Frantar et al. 2023, the weights' Cholesky update). The last value is the bias, so it
    takes up what remains on average. Weights are clamped to ±32767 (the clamp's error is moved on
    too), the bias is not (its limit is checked by the caller)."""
    n = len(target)
    scale = np.sqrt(np.maximum(np.diag(moments), 1e-300))
    unit = moments / scale[:, None] / scale[None, :] + DAMPING * np.eye(n)
    # unit = R Rᵀ with R upper (the Cholesky factor of the index-reversed matrix, reversed back), so
    # unit⁻¹ = Uᵀ U with U = R⁻¹ upper: the factor OPTQ needs, without inverting `unit` itself
    r = np.linalg.cholesky(unit[::-1, ::-1])[::-1, ::-1]
    from scipy.linalg import solve_triangular  # here: scipy is 0.4 s of every `host` start

    u = solve_triangular(r, np.eye(n), lower=False) / scale[None, :]
    w = np.array(target, dtype=float)
    q = np.zeros(n, dtype=np.int64)
    clamped = 0
    for j in range(n):
        v = math.floor(w[j] + 0.5)
        if j < n - 1 and abs(v) > INT16_MAX:
            v, clamped = int(math.copysign(INT16_MAX, v)), clamped + 1
        q[j] = v
        err = (w[j] - v) / u[j, j]
        w[j + 1 :] -= err * u[j, j + 1 :]
    return q, clamped


def quantise(
    model: FloatModel,
    calibration: Calibration | None = None,
    shift: int | None = None,
    windows: Iterable[np.ndarray] | None = None,
    scheme: str | None = None,
) -> Quantised:
    """The fixed-point model of ``model`` (below); ``shift`` forces a shift (tests).

    ``windows``, the training samples as raw counts (n, m, L) (an iterable of arrays, one per
    trial), selects the ``error-feedback`` scheme (the default when given); without them, or with
    ``scheme="nearest"``, every value is rounded on its own (the only scheme of weights format v1).

    Raises PneumaError when the model cannot be put in the firmware's format: a weight too large
    for int16 at every shift >= 0 (names the weights and the largest shift that would fit), a bias
    beyond 2^46 mdeg, or a model over psi without a calibration.

    ``shared/readout_format.md`` §4 gives the folding; for a model over counts with per-feature
    means μ_ik and scales σ_ik (lag k of sensor i) and a chosen ``shift``:

    - ``centre[i] = round(mean_k μ_ik)`` clamped to 0..32767 (one centre per sensor: the
      firmware centres a sample once, when it enters the history);
    - ``W[i][k] ≈ 1000 · 2^shift · β_ik / σ_ik``;
    - ``bias ≈ 1000 · 2^shift · (β₀ + Σ_ik β_ik · (centre[i] − μ_ik) / σ_ik)``, which
      absorbs the rounding of the centres and the lag-to-lag differences of the means;
    - ``shift`` = the largest in 0..30 with every rounded |W| <= 32767 and |bias| < 2^46
      (error-feedback also tries one less and keeps the better of the two on the training samples).

    How the real values become integers (the scheme): ``nearest`` rounds each on its own, half up
    (floor(x + 1/2)); ``error-feedback`` (the default with training samples) rounds them in turn
    and moves each rounding error onto the values not yet rounded, the bias last, optimally for the
    training inputs' second moments (OPTQ, Frantar et al., ICLR 2023). The firmware computes the
    same either way. If no shift fits even at 0, :func:`quantise` raises PneumaError naming the
    weights and the largest shift that would fit (which is then negative: outside the format).

    A model over psi is folded through a counts -> psi calibration ``psi = gain · (counts − offset)``
    (``shared/calibration.md`` §2): μ_counts = offset + μ_psi / gain, σ_counts = σ_psi / gain.

    **The proof** (:class:`OverflowProof`), over every sequence of counts the ADCs can produce
    (int16, clamped to 0..32767 before centring, so d_i ranges over [−centre_i, 32767 − centre_i]
    independently at every lag): the accumulator's exact range is
    ``[Σ min(W·lo, W·hi), Σ max(W·lo, W·hi)]``, attained by some input; from it follow the ranges
    of y = acc + bias and of θ̂. The report gives each bound beside its limit and the headroom in
    bits: the AVR kernel's 40-bit register (|acc| < 2^39), int64 for y (the firmware's rounding
    needs |y| < 2^62), and int32 for θ̂ (beyond it the firmware saturates and flags the tick).
    """
    scheme = scheme or ("error-feedback" if windows is not None else "nearest")
    if scheme not in SCHEMES:
        raise PneumaError(f"quantisation scheme {scheme!r}: expected one of {', '.join(SCHEMES)}")
    if scheme == "error-feedback" and windows is None:
        raise PneumaError("error-feedback rounding needs the training samples (windows)")
    mu, sigma, counts_per = counts_domain(model, calibration)
    m, lags = model.m, model.lags
    beta = model.coef.reshape(lags, m).T  # (m, L)
    mu_ik, sigma_ik = mu.reshape(lags, m).T, sigma.reshape(lags, m).T
    centre_real = mu_ik.mean(axis=1)
    centres_clamped = int(np.sum((centre_real < -0.5) | (centre_real > COUNT_MAX + 0.5)))
    centres = np.clip(round_half_up(centre_real), 0, COUNT_MAX)
    w_mdeg = MDEG_PER_DEG * beta / sigma_ik  # mdeg per count, per term
    b_mdeg = MDEG_PER_DEG * (model.intercept + float(np.sum(beta * (centres[:, None] - mu_ik) / sigma_ik)))
    if not (np.all(np.isfinite(w_mdeg)) and math.isfinite(b_mdeg)):
        raise PneumaError("the model's weights are not finite: nothing to quantise")

    def fits(s: int) -> bool:
        return float(np.max(np.abs(np.floor(w_mdeg * 2.0**s + 0.5)), initial=0.0)) <= INT16_MAX  # in float: no wrap

    # the largest shift at which every weight fits int16, searched past the format's range both ways
    limit = next((s for s in range(62, -64, -1) if fits(s)), None)
    if limit is None or limit < 0:
        too_big = np.argwhere(np.abs(np.floor(w_mdeg + 0.5)) > INT16_MAX)
        names = ", ".join(_feature_name(model.sensors, i, k) for i, k in too_big[:3])
        more = f" and {len(too_big) - 3} more" if len(too_big) > 3 else ""
        worst = float(np.max(np.abs(w_mdeg)))
        raise PneumaError(
            f"cannot quantise: {names}{more} exceed int16 even at shift 0 (largest |W| = "
            f"{worst:,.0f} mdeg per count, limit {INT16_MAX}); the largest safe scaling is shift "
            f"{limit if limit is not None else '< -63'}, below the format's minimum of 0"
        )
    candidates = [
        s for s in range(min(limit, MAX_SHIFT), -1, -1) if abs(int(math.floor(b_mdeg * 2.0**s + 0.5))) < BIAS_LIMIT
    ]
    if shift is not None:
        if not 0 <= shift <= MAX_SHIFT:
            raise PneumaError(f"shift {shift}: expected 0..{MAX_SHIFT}")
        if not fits(shift) or abs(int(math.floor(b_mdeg * 2.0**shift + 0.5))) >= BIAS_LIMIT:
            raise PneumaError(
                f"shift {shift} does not fit the format: the largest that does is "
                f"{candidates[0] if candidates else 'none'}"
            )
        tried = [shift]
    elif not candidates:
        raise PneumaError(
            f"cannot quantise: the bias {b_mdeg:,.0f} mdeg exceeds 2^46 at every shift that "
            f"fits the weights (0..{min(limit, MAX_SHIFT)})"
        )
    else:
        tried = candidates[:2] if scheme == "error-feedback" else candidates[:1]
    real = np.append(w_mdeg.ravel(), b_mdeg)
    moments, n_samples = (
        second_moments(centres.tolist(), windows) if scheme == "error-feedback" and windows is not None else (None, 0)
    )
    best = None
    for s in tried:
        if moments is None:
            q = np.append(round_half_up(w_mdeg * 2.0**s).ravel(), math.floor(b_mdeg * 2.0**s + 0.5))
            rms, clamped = None, 0
        else:
            q, clamped = _error_feedback(real * 2.0**s, moments)
            e = q / 2.0**s - real
            rms = math.sqrt(max(float(e @ moments @ e) / n_samples, 0.0))  # mdeg, on the training samples
        if abs(int(q[-1])) >= BIAS_LIMIT:
            continue
        if best is None or (rms is not None and best[2] is not None and rms < best[2]):
            best = (s, q, rms, clamped)
    if best is None:
        raise PneumaError("cannot quantise: the bias exceeds 2^46 after error-feedback rounding")
    chosen, q, rms, clamped = best
    weights = q[:-1].reshape(m, lags)
    fixed = FixedModel.of(model.sensors, lags, centres.tolist(), weights, int(q[-1]), chosen)
    return Quantised(
        fixed,
        limit,
        int(np.max(np.abs(weights), initial=0)),
        clamped,
        centres_clamped,
        _prove(fixed),
        counts_per,
        scheme,
        rms,
    )


def restore(model: FloatModel, calibration: Calibration | None, stored: dict) -> Quantised:
    """The :class:`Quantised` that ``model.json`` stored (``Quantised.summary()``) for ``model``, when
    its integers cannot be derived again without the training samples (error-feedback). Refused when
    its hash is not the hash of its numbers or its centres are not the float model's (an edited file)."""
    ref = quantise(model, calibration, scheme="nearest")  # centres, shift limit: what the float model says
    try:
        d = stored["model"]
        fixed = FixedModel.of(d["sensors"], d["lags"], d["centres"], d["weights"], d["bias"], d["shift"])
        stated = int(str(d["hash"]), 16)
        scheme, rms = str(stored["scheme"]), stored.get("train_rms_mdeg")
    except (KeyError, TypeError, ValueError) as e:
        raise PneumaError(f"the stored fixed-point model is malformed ({type(e).__name__}: {e})") from None
    if (
        scheme not in SCHEMES
        or stated != fixed.hash
        or fixed.centres != ref.model.centres
        or fixed.sensors != ref.model.sensors
        or fixed.lags != ref.model.lags
    ):
        raise PneumaError(
            f"the stored fixed-point model (hash {d['hash']}) is not one its float model folds into: "
            "the file was edited"
        )
    return Quantised(
        fixed,
        ref.shift_limit_weights,
        int(np.max(np.abs(fixed.weight_array()), initial=0)),
        int(stored.get("weights_saturated", 0)),
        ref.centres_clamped,
        _prove(fixed),
        ref.counts_per,
        scheme,
        None if rms is None else float(rms),
    )


def psi_to_counts(windows: np.ndarray, sensors: Sequence[int], calibration: Calibration) -> np.ndarray:
    """The counts the firmware would have read for pressure windows (n, m, L) of ``sensors``:
    the calibration inverted, rounded half up and clamped to 0..32767."""
    offset = np.asarray(calibration.sensor_offset_counts, dtype=float)[list(sensors)][None, :, None]
    gain = np.asarray(calibration.sensor_gain_psi_per_count, dtype=float)[list(sensors)][None, :, None]
    return np.clip(round_half_up(offset + np.asarray(windows, dtype=float) / gain), 0, COUNT_MAX)
