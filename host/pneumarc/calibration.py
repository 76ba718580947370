"""Counts and codes into physical units on the host, from ``shared/calibration.md``: :class:`Calibration`.
It is stored in every trial's metadata, so a trial file says which numbers turned its counts into psi;
the board's EEPROM record (``shared/eeprom_layout.md``) holds the same numbers in milli-counts and
nano-psi per count (:func:`offset_to_mcounts`, :func:`gain_to_npsi` and back).
"""

from __future__ import annotations

import math
import reprlib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from numbers import Real
from typing import Any

import numpy as np

from pneumarc.errors import PneumaError

ADS1115_FSR_V = {0: 6.144, 1: 4.096, 2: 2.048, 3: 1.024, 4: 0.512, 5: 0.256, 6: 0.256, 7: 0.256}
"""Full-scale range per PGA field (Config bits 11:9), TI SBAS444D Table 8."""
TRANSDUCER_ZERO_V = 0.5
TRANSDUCER_SPAN_V = 4.0
TRANSDUCER_SPAN_PSI = 30.0
DAC_UNKNOWN = 0xFFFF
POUCHES = 5
SEGMENT_SENSORS = 3
CHANNELS = POUCHES + SEGMENT_SENSORS
CHANNEL_NAMES = ("P1", "P2", "P3", "P4", "P5", "S2", "S3", "S4")
"""The record's channels (eeprom_layout.md): 0..4 pouches P1..P5, 5..7 the segment sensors of segments 2..4."""
MCOUNTS_PER_COUNT = 1000
NPSI_PER_PSI = 1_000_000_000
OFFSET_MCOUNTS_MIN, OFFSET_MCOUNTS_MAX = -32768 * MCOUNTS_PER_COUNT, 32767 * MCOUNTS_PER_COUNT
"""An offset is a count the ADS1115 can return (i16), in milli-counts."""
GAIN_NPSI_MAX = 2**32 - 1
"""The record's gain is a u32 of nano-psi per count: at most 4.29 psi per count; 0 means not fitted."""


_LISTS = {
    "sensor_offset_counts": (POUCHES, "P1..P5"),
    "sensor_gain_psi_per_count": (POUCHES, "P1..P5"),
    "dac_offset_codes": (3, "the regulators of segments 2..4"),
    "dac_gain_codes_per_psi": (3, "the regulators of segments 2..4"),
    "segment_offset_counts": (SEGMENT_SENSORS, "S2..S4"),
    "segment_gain_psi_per_count": (SEGMENT_SENSORS, "S2..S4"),
    "fitted": (CHANNELS, ", ".join(CHANNEL_NAMES)),
}
"""The list fields of :class:`Calibration`'s dict: how many values each has, and which channels they are."""


def _finite(v: Any) -> bool:
    """A number (not a flag) that is not NaN or infinite, and that a float can hold."""
    if isinstance(v, bool) or not isinstance(v, Real):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def lsb_volts(pga: int) -> float:
    """One ADS1115 count in volts at PGA field ``pga``: FSR / 2^15."""
    if pga not in ADS1115_FSR_V:
        raise PneumaError(f"ADS1115 PGA field {pga}: expected 0..7 (Config bits 11:9)")
    return ADS1115_FSR_V[pga] / 32768.0


def nominal_sensor(pga: int = 0) -> tuple[float, float]:
    """(offset counts, gain psi/count) of the nominal 0.5-4.5 V, 0-30 psi transducer at ``pga``."""
    lsb = lsb_volts(pga)
    return TRANSDUCER_ZERO_V / lsb, lsb * TRANSDUCER_SPAN_PSI / TRANSDUCER_SPAN_V


def _round_half_up(x: float) -> int:
    return math.floor(x + 0.5)


def offset_to_mcounts(offset_counts: float, where: str = "offset") -> int:
    """An offset in counts as the record stores it: milli-counts, rounded half up; a one-line
    PneumaError when it is not a count the ADS1115 can return."""
    if not math.isfinite(offset_counts):
        raise PneumaError(f"{where}: offset {offset_counts} counts is not a number")
    m = _round_half_up(offset_counts * MCOUNTS_PER_COUNT)
    if not OFFSET_MCOUNTS_MIN <= m <= OFFSET_MCOUNTS_MAX:
        raise PneumaError(f"{where}: offset {offset_counts:g} counts is outside the ADS1115's -32768..32767")
    return m


def gain_to_npsi(gain_psi_per_count: float, where: str = "gain") -> int:
    """A gain in psi per count as the record stores it: nano-psi per count, rounded half up; a
    one-line PneumaError unless it is > 0 and fits the record's u32 (0 would mean "not fitted")."""
    if not math.isfinite(gain_psi_per_count) or gain_psi_per_count <= 0:
        raise PneumaError(f"{where}: gain {gain_psi_per_count:g} psi/count: the board stores a gain > 0")
    n = _round_half_up(gain_psi_per_count * NPSI_PER_PSI)
    if n < 1 or n > GAIN_NPSI_MAX:
        raise PneumaError(
            f"{where}: gain {gain_psi_per_count:g} psi/count is outside what the board stores "
            f"(1e-9 to {GAIN_NPSI_MAX / NPSI_PER_PSI:.4g} psi/count)"
        )
    return n


def mcounts_to_offset(offset_mcounts: int) -> float:
    """A stored offset back in counts."""
    return offset_mcounts / MCOUNTS_PER_COUNT


def npsi_to_gain(gain_npsi_per_count: int) -> float:
    """A stored gain back in psi per count."""
    return gain_npsi_per_count / NPSI_PER_PSI


@dataclass(frozen=True)
class Calibration:
    """Per-pouch ADC calibration (P1..P5) and per-channel regulator calibration (segments 2-4).

    - **ADS1115 counts -> pouch pressure** (section 2): ``psi = gain * (counts - offset)``, nominal
      ``offset = 2666.67`` counts (0.5 V) and ``gain = 1.40625e-3`` psi/count (187.5 uV per count
      at PGA +/-6.144 V, 30 psi over 4 V). Per-sensor values replace the nominal ones when the lab
      has fitted them.
    - **MCP4725 code -> commanded pressure** (section 1): ``psi = (code - offset) / gain`` with
      offset 0 and 136.5 codes/psi. ``0xFFFF`` in telemetry means "unknown" and maps to NaN.
    - The segment pressure sensors of segments 2..4 (the record's channels 5..7) convert like the
      pouches. ``fitted`` says per channel (:data:`CHANNEL_NAMES`) whether its numbers were fitted
      (a board record's, a bench fit's) or are the nominal ones.
    """

    sensor_offset_counts: tuple[float, ...] = field(default_factory=lambda: (nominal_sensor()[0],) * POUCHES)
    sensor_gain_psi_per_count: tuple[float, ...] = field(default_factory=lambda: (nominal_sensor()[1],) * POUCHES)
    dac_offset_codes: tuple[float, ...] = (0.0, 0.0, 0.0)
    dac_gain_codes_per_psi: tuple[float, ...] = (136.5, 136.5, 136.5)
    source: str = "nominal (shared/calibration.md)"
    segment_offset_counts: tuple[float, ...] = field(default_factory=lambda: (nominal_sensor()[0],) * SEGMENT_SENSORS)
    segment_gain_psi_per_count: tuple[float, ...] = field(
        default_factory=lambda: (nominal_sensor()[1],) * SEGMENT_SENSORS
    )
    fitted: tuple[bool, ...] = (False,) * CHANNELS

    @classmethod
    def nominal(cls, pga: int = 0) -> Calibration:
        """The datasheet numbers at ADS1115 PGA field ``pga`` (0: +/-6.144 V, the firmware's)."""
        offset, gain = nominal_sensor(pga)
        return cls(
            (offset,) * POUCHES,
            (gain,) * POUCHES,
            source=f"nominal at ADS1115 PGA field {pga}",
            segment_offset_counts=(offset,) * SEGMENT_SENSORS,
            segment_gain_psi_per_count=(gain,) * SEGMENT_SENSORS,
        )

    @classmethod
    def from_record(cls, channels: Sequence[tuple[int, int]], source: str, pga: int = 0) -> Calibration:
        """From a board record's channels ``(offset_mcounts, gain_npsi_per_count)``, 0..7: a
        channel whose gain is 0 was not fitted and gets the nominal numbers at ``pga``."""
        if len(channels) != CHANNELS:
            raise PneumaError(f"a calibration record has {CHANNELS} channels, got {len(channels)}")
        cal = cls.nominal(pga)
        for i, (offset_mcounts, gain_npsi) in enumerate(channels):
            if gain_npsi:
                cal = cal.with_channel(i, mcounts_to_offset(offset_mcounts), npsi_to_gain(gain_npsi))
        return replace(cal, source=source)

    def channel(self, i: int) -> tuple[float, float]:
        """(offset counts, gain psi/count) of channel ``i`` (0..4 pouches, 5..7 segment sensors)."""
        if not 0 <= i < CHANNELS:
            raise PneumaError(f"calibration channel {i}: expected 0..{CHANNELS - 1}")
        if i < POUCHES:
            return self.sensor_offset_counts[i], self.sensor_gain_psi_per_count[i]
        return self.segment_offset_counts[i - POUCHES], self.segment_gain_psi_per_count[i - POUCHES]

    def with_channel(self, i: int, offset_counts: float, gain_psi_per_count: float) -> Calibration:
        """A copy with channel ``i`` set to these fitted numbers (``fitted[i]`` becomes True)."""
        self.channel(i)  # range check
        fitted = tuple(f or j == i for j, f in enumerate(self.fitted))
        if i < POUCHES:
            off, gain = list(self.sensor_offset_counts), list(self.sensor_gain_psi_per_count)
            off[i], gain[i] = offset_counts, gain_psi_per_count
            return replace(self, sensor_offset_counts=tuple(off), sensor_gain_psi_per_count=tuple(gain), fitted=fitted)
        off, gain = list(self.segment_offset_counts), list(self.segment_gain_psi_per_count)
        off[i - POUCHES], gain[i - POUCHES] = offset_counts, gain_psi_per_count
        return replace(self, segment_offset_counts=tuple(off), segment_gain_psi_per_count=tuple(gain), fitted=fitted)

    def to_record(self) -> list[tuple[int, int]]:
        """The channels as a board record stores them, ``(offset_mcounts, gain_npsi_per_count)``:
        a fitted channel's numbers rounded (range-checked, one-line errors naming the channel),
        a channel that is not fitted as gain 0 (the board's "use nominal")."""
        out = []
        for i, name in enumerate(CHANNEL_NAMES):
            offset, gain = self.channel(i)
            m = offset_to_mcounts(offset, f"calibration {name}")
            out.append((m, gain_to_npsi(gain, f"calibration {name}") if self.fitted[i] else 0))
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Calibration:
        """From :meth:`to_dict`'s dict (one without the segment sensors or ``fitted``, as older trials
        have, gets the defaults); a one-line PneumaError naming the field for an unknown field, a
        list of the wrong length, a number that is not finite, a flag that is not true or false."""
        if not isinstance(d, Mapping):
            raise PneumaError(f"calibration: expected an object of fields, got {type(d).__name__}")
        known = [f.name for f in fields(cls)]
        unknown = [str(k) for k in d if k not in known]
        if unknown:
            raise PneumaError(f"calibration: unknown field {', '.join(unknown)} (expected {', '.join(known)})")
        kwargs: dict[str, Any] = {}
        for name, value in d.items():
            if name == "source":
                if not isinstance(value, str):
                    raise PneumaError(f"calibration: source must be text, got {reprlib.repr(value)}")
                kwargs[name] = value
                continue
            length, kind = _LISTS[name]
            if not isinstance(value, (list, tuple)) or len(value) != length:
                got = f"{len(value)} values" if isinstance(value, (list, tuple)) else reprlib.repr(value)
                raise PneumaError(f"calibration: {name} must be a list of {length} ({kind}), got {got}")
            for i, v in enumerate(value):
                if name == "fitted":
                    if not isinstance(v, (bool, np.bool_)):
                        raise PneumaError(f"calibration: fitted[{i}] must be true or false, got {reprlib.repr(v)}")
                elif not _finite(v):
                    raise PneumaError(f"calibration: {name}[{i}] must be a finite number, got {reprlib.repr(v)}")
            kwargs[name] = tuple(value)
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def counts_to_psi(self, counts: np.ndarray) -> np.ndarray:
        """Pouch pressures (psi) from counts shaped (..., 5), P1..P5 in the last axis."""
        c = np.asarray(counts, dtype=float)
        return (c - np.asarray(self.sensor_offset_counts)) * np.asarray(self.sensor_gain_psi_per_count)

    def dac_to_psi(self, codes: np.ndarray) -> np.ndarray:
        """Commanded pressures (psi) from codes shaped (..., 3); 0xFFFF (unknown) gives NaN."""
        c = np.asarray(codes, dtype=float)
        psi = (c - np.asarray(self.dac_offset_codes)) / np.asarray(self.dac_gain_codes_per_psi)
        return np.where(c == DAC_UNKNOWN, np.nan, np.maximum(psi, 0.0))
