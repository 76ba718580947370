"""Independent Python reference of the PneumaRC readout, weights format v2.

Written from shared/readout_format.md, not from the C code: Python integers are exact, so
every step below is the mathematical definition (no int64 emulation needed). The simavr bench
uses it to produce the expected values that the AVR kernel must reproduce bit for bit.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence

FORMAT_VERSION = 2
MAX_SENSORS = 5
INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1


def canonical_bytes(
    sensors: Sequence[int],
    lags: int,
    centres: Sequence[int],
    weights: Sequence[Sequence[int]],
    bias: int,
    shift: int,
) -> bytes:
    """The canonical serialisation of a model (little-endian), input of kReadoutWeightsHash."""
    m = len(sensors)
    out = struct.pack("<BBB", FORMAT_VERSION, m, lags)
    out += bytes(sensors)
    out += struct.pack(f"<{m}h", *centres)
    for row in weights:
        out += struct.pack(f"<{lags}h", *row)
    out += struct.pack("<qB", bias, shift)
    return out


def model_hash(*args, **kwargs) -> int:
    """CRC-32/ISO-HDLC (zlib.crc32) of canonical_bytes()."""
    return zlib.crc32(canonical_bytes(*args, **kwargs)) & 0xFFFFFFFF


def centre(raw: int, centre_counts: int) -> int:
    """d = clamp(raw, 0, 32767) - centre."""
    return min(max(raw, 0), 32767) - centre_counts


def dot(weights: Sequence[Sequence[int]], windows: Sequence[Sequence[int]]) -> int:
    """sum_i sum_k W[i][k] * window_i[k], window_i[0] the newest sample."""
    return sum(w * d for wrow, drow in zip(weights, windows, strict=True) for w, d in zip(wrow, drow, strict=True))


def finish(acc: int, bias: int, shift: int) -> tuple[int, bool]:
    """(theta_mdeg, saturated) = saturate_int32(floor((acc + bias + half) / 2**shift))."""
    y = acc + bias
    if shift > 0:
        y += 1 << (shift - 1)
    q = y >> shift  # Python's >> on int is floor division by 2**shift, as the spec requires
    if q > INT32_MAX:
        return INT32_MAX, True
    if q < INT32_MIN:
        return INT32_MIN, True
    return q, False


def run(
    sensors: Sequence[int],
    lags: int,
    centres: Sequence[int],
    weights: Sequence[Sequence[int]],
    bias: int,
    shift: int,
    ticks: Sequence[Sequence[int]],
) -> list[tuple[int, bool, bool]]:
    """(theta_mdeg, warming, saturated) after each tick of raw counts (5 per tick)."""
    history: list[list[int]] = [[] for _ in sensors]  # newest first, unbounded
    out = []
    for n, raw in enumerate(ticks, start=1):
        for i, s in enumerate(sensors):
            history[i].insert(0, centre(raw[s], centres[i]))
        windows = [(h + [0] * lags)[:lags] for h in history]
        theta, sat = finish(dot(weights, windows), bias, shift)
        out.append((theta, n < lags, sat))
    return out
