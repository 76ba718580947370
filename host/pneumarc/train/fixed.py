"""The firmware's integer readout on the host, bit for bit (weights format v2): the host side of
``shared/readout_format.md``. :class:`FixedModel` (a header's numbers, validated as the firmware does),
:func:`model_hash` (§6), :func:`emulate` and :func:`emulate_windows` (§1, §3).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pneumarc.errors import PneumaError

FORMAT_VERSION = 2
MAX_SENSORS = 5
MAX_LAGS = 102
MAX_TERMS = 511
MAX_SHIFT = 30
BIAS_LIMIT = 1 << 46  # |bias| < 2^46
COUNT_MAX = 32767  # the largest count of a single-ended ADS1115 input; negatives clamp to 0
INT16_MIN, INT16_MAX = -(1 << 15), (1 << 15) - 1
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
ACC_LIMIT = 1 << 39  # the AVR kernel's 40-bit signed accumulator holds |acc| < 2^39


@dataclass(frozen=True)
class FixedModel:
    """One integer readout model: what ``readout_weights.h`` holds.

    ``sensors`` are 0-based pouch indices (P1 = 0), strictly ascending; ``weights[i][k]``
    multiplies the centred sample of ``sensors[i]`` from ``k`` ticks ago (k = 0 the newest);
    ``bias`` is in units of 2^-shift millidegrees.
    """

    sensors: tuple[int, ...]
    lags: int
    centres: tuple[int, ...]
    weights: tuple[tuple[int, ...], ...]
    bias: int
    shift: int

    def __post_init__(self) -> None:
        validate(self)

    @classmethod
    def of(
        cls, sensors: Sequence[int], lags: int, centres: Sequence[int], weights: ArrayLike, bias: int, shift: int
    ) -> FixedModel:
        """Builds a model from any integer sequences or arrays (weights shaped (m, L))."""
        w = np.asarray(weights)
        if w.ndim != 2:
            raise PneumaError(f"weights: expected an (m, L) table, got shape {w.shape}")
        return cls(
            tuple(int(s) for s in sensors),
            int(lags),
            tuple(int(c) for c in centres),
            tuple(tuple(int(v) for v in row) for row in w.tolist()),
            int(bias),
            int(shift),
        )

    @property
    def m(self) -> int:
        return len(self.sensors)

    def weight_array(self) -> np.ndarray:
        """The weights as an int64 (m, L) array."""
        return np.array(self.weights, dtype=np.int64).reshape(self.m, self.lags)

    @property
    def hash(self) -> int:
        """``kReadoutWeightsHash``: :func:`model_hash` of this model."""
        return model_hash(self)


def validate(model: FixedModel) -> None:
    """Raises PneumaError unless the firmware would accept ``model`` (readout.h's
    ``validateReadoutModel``, and the int16 types of the header's arrays)."""
    m, lags = len(model.sensors), model.lags
    if not 1 <= m <= MAX_SENSORS:
        raise PneumaError(f"expected 1..{MAX_SENSORS} sensors, got {m}")
    if not 1 <= lags <= MAX_LAGS:
        raise PneumaError(f"expected 1..{MAX_LAGS} lags, got {lags}")
    if m * lags > MAX_TERMS:
        raise PneumaError(f"{m} sensors x {lags} lags = {m * lags} terms: the accumulator proof allows {MAX_TERMS}")
    if any(not 0 <= s < MAX_SENSORS for s in model.sensors) or any(
        b <= a for a, b in zip(model.sensors, model.sensors[1:], strict=False)
    ):
        raise PneumaError(f"sensors {list(model.sensors)}: expected pouch indices 0..4, strictly ascending")
    if len(model.centres) != m or any(not 0 <= c <= COUNT_MAX for c in model.centres):
        raise PneumaError(f"centres {list(model.centres)}: expected {m} values in 0..{COUNT_MAX}")
    if len(model.weights) != m or any(len(row) != lags for row in model.weights):
        raise PneumaError(
            f"weights: expected {m} sensors x {lags} lags, got {[len(row) for row in model.weights]} values per sensor"
        )
    if any(not INT16_MIN <= w <= INT16_MAX for row in model.weights for w in row):
        raise PneumaError(f"weights: expected int16 values ({INT16_MIN}..{INT16_MAX})")
    if not -BIAS_LIMIT < model.bias < BIAS_LIMIT:
        raise PneumaError(f"bias {model.bias}: expected |bias| < 2^46")
    if not 0 <= model.shift <= MAX_SHIFT:
        raise PneumaError(f"shift {model.shift}: expected 0..{MAX_SHIFT}")


def canonical_bytes(model: FixedModel) -> bytes:
    """The little-endian serialisation that ``kReadoutWeightsHash`` covers (§6)."""
    m = model.m
    out = struct.pack("<BBB", FORMAT_VERSION, m, model.lags) + bytes(model.sensors)
    out += struct.pack(f"<{m}h", *model.centres)
    out += b"".join(struct.pack(f"<{model.lags}h", *row) for row in model.weights)
    return out + struct.pack("<qB", model.bias, model.shift)


def model_hash(model: FixedModel) -> int:
    """CRC-32/ISO-HDLC (``zlib.crc32``) of :func:`canonical_bytes`."""
    return zlib.crc32(canonical_bytes(model)) & 0xFFFFFFFF


def _finish(y: np.ndarray, shift: int) -> tuple[np.ndarray, np.ndarray]:
    """(theta int32, saturated) from y = acc + bias: round half up, arithmetic shift, int32 clip."""
    if shift > 0:
        y = (y + np.int64(1 << (shift - 1))) >> np.int64(shift)  # >> on int64 is floor division
    theta = np.clip(y, INT32_MIN, INT32_MAX)
    return theta.astype(np.int32), theta != y


def _centred(model: FixedModel, counts: np.ndarray) -> np.ndarray:
    """d = clamp(counts, 0, 32767) - centre, int64, for counts shaped (..., m)."""
    return np.clip(counts, 0, COUNT_MAX) - np.asarray(model.centres, dtype=np.int64)


def _as_counts(raw: ArrayLike, what: str) -> np.ndarray:
    a = np.asarray(raw)
    if a.dtype.kind == "f":
        if not np.all(np.isfinite(a)):
            raise PneumaError(f"{what}: counts must be finite integers, got NaN or inf")
        if not np.all(a == np.round(a)):
            raise PneumaError(f"{what}: counts must be integers")
    elif a.dtype.kind not in "iu":
        raise PneumaError(f"{what}: expected integer ADC counts, got {a.dtype}")
    a = a.astype(np.int64)
    if a.size and (a.min() < INT16_MIN or a.max() > INT16_MAX):
        raise PneumaError(f"{what}: ADS1115 counts are int16 ({INT16_MIN}..{INT16_MAX}), got {a.min()}..{a.max()}")
    return a


@dataclass(frozen=True)
class Emulation:
    """What the firmware reports on each tick: θ̂ (mdeg, int32) and the two readout flags."""

    theta_mdeg: np.ndarray
    warming: np.ndarray
    saturated: np.ndarray


def emulate(model: FixedModel, raw: ArrayLike) -> Emulation:
    """The firmware's readout on ``raw`` (T, 5) ADS1115 counts (indexed by pouch, as telemetry's
    ``adc_counts``), tick by tick from a reset: lags before the first tick are d = 0 and
    ``warming`` is set for ticks 1..L-1 (§1).

    Everything is exact integer arithmetic in int64: |W| <= 32768 and |d| <= 32767 give products
    below 2^30, at most 511 of them give |acc| < 2^39, and |bias| < 2^46 keeps acc + bias + 2^29
    far inside int64 (§2). numpy's integer matmul has no rounding, and wraps only past 2^63.
    """
    counts = _as_counts(raw, "raw counts")
    if counts.ndim != 2 or counts.shape[1] != MAX_SENSORS:
        raise PneumaError(f"raw counts: expected (ticks, {MAX_SENSORS}) by pouch, got shape {counts.shape}")
    d = _centred(model, counts[:, list(model.sensors)])
    n, lags = d.shape[0], model.lags
    padded = np.vstack([np.zeros((lags - 1, model.m), dtype=np.int64), d])
    w = model.weight_array()
    acc = np.zeros(n, dtype=np.int64)
    for k in range(lags):
        acc += padded[lags - 1 - k : lags - 1 - k + n] @ w[:, k]
    theta, saturated = _finish(acc + np.int64(model.bias), model.shift)
    return Emulation(theta, np.arange(1, n + 1) < lags, saturated)


def emulate_windows(model: FixedModel, windows: ArrayLike) -> Emulation:
    """θ̂ for full windows of counts shaped (N, m, L): ``windows[n, i, k]`` is the raw count of
    ``sensors[i]`` from k ticks ago (what the firmware's history holds once warm)."""
    counts = _as_counts(windows, "count windows")
    if counts.ndim != 3 or counts.shape[1:] != (model.m, model.lags):
        raise PneumaError(f"count windows: expected (N, {model.m}, {model.lags}), got shape {counts.shape}")
    d = np.clip(counts, 0, COUNT_MAX) - np.asarray(model.centres, dtype=np.int64)[None, :, None]
    acc = np.einsum("nik,ik->n", d, model.weight_array())  # integer einsum: exact
    theta, saturated = _finish(acc + np.int64(model.bias), model.shift)
    return Emulation(theta, np.zeros(len(theta), dtype=bool), saturated)


def emulate_range_flag(
    sensors: Sequence[int], min_counts: Sequence[int], max_counts: Sequence[int], raw: ArrayLike, lags: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The firmware's ``readout_out_of_range`` (range_check.h, ``shared/readout_format.md`` §8) on ``raw``
    (T, 5) counts by pouch, from a reset on: (flag (T,), below (T, 5), above (T, 5)). A tick is out
    when a sensor's clamped count is below its minimum or above its maximum; the flag holds for
    ``lags`` ticks from it (while that sample is in the window)."""
    counts = _as_counts(raw, "raw counts")
    if counts.ndim != 2 or counts.shape[1] != MAX_SENSORS:
        raise PneumaError(f"raw counts: expected (ticks, {MAX_SENSORS}) by pouch, got shape {counts.shape}")
    if not 1 <= lags <= MAX_LAGS:
        raise PneumaError(f"expected 1..{MAX_LAGS} lags, got {lags}")
    cols = list(sensors)
    c = np.clip(counts[:, cols], 0, COUNT_MAX)
    below = np.zeros(counts.shape, dtype=bool)
    above = np.zeros(counts.shape, dtype=bool)
    below[:, cols] = c < np.asarray(min_counts, dtype=np.int64)
    above[:, cols] = (c > np.asarray(max_counts, dtype=np.int64)) & ~below[:, cols]
    out = np.concatenate([[0], np.cumsum((below | above).any(axis=1))])
    t = np.arange(1, len(counts) + 1)
    return out[t] - out[np.maximum(t - lags, 0)] > 0, below, above
