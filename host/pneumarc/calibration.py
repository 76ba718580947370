"""Counts and codes into physical units on the host, from ``shared/calibration.md``: :class:`Calibration`.
It is stored in every trial's metadata, so a trial file says which numbers turned its counts into psi.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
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


def lsb_volts(pga: int) -> float:
    """One ADS1115 count in volts at PGA field ``pga``: FSR / 2^15."""
    if pga not in ADS1115_FSR_V:
        raise PneumaError(f"ADS1115 PGA field {pga}: expected 0..7 (Config bits 11:9)")
    return ADS1115_FSR_V[pga] / 32768.0


def nominal_sensor(pga: int = 0) -> tuple[float, float]:
    """(offset counts, gain psi/count) of the nominal 0.5-4.5 V, 0-30 psi transducer at ``pga``."""
    lsb = lsb_volts(pga)
    return TRANSDUCER_ZERO_V / lsb, lsb * TRANSDUCER_SPAN_PSI / TRANSDUCER_SPAN_V


@dataclass(frozen=True)
class Calibration:
    """Per-pouch ADC calibration (P1..P5) and per-channel regulator calibration (segments 2-4).

    - **ADS1115 counts -> pouch pressure** (section 2): ``psi = gain * (counts - offset)``, nominal
      ``offset = 2666.67`` counts (0.5 V) and ``gain = 1.40625e-3`` psi/count (187.5 uV per count
      at PGA +/-6.144 V, 30 psi over 4 V). Per-sensor values replace the nominal ones when the lab
      has fitted them.
    - **MCP4725 code -> commanded pressure** (section 1): ``psi = (code - offset) / gain`` with
      offset 0 and 136.5 codes/psi. ``0xFFFF`` in telemetry means "unknown" and maps to NaN.
    """

    sensor_offset_counts: tuple[float, ...] = field(default_factory=lambda: (nominal_sensor()[0],) * POUCHES)
    sensor_gain_psi_per_count: tuple[float, ...] = field(default_factory=lambda: (nominal_sensor()[1],) * POUCHES)
    dac_offset_codes: tuple[float, ...] = (0.0, 0.0, 0.0)
    dac_gain_codes_per_psi: tuple[float, ...] = (136.5, 136.5, 136.5)
    source: str = "nominal (shared/calibration.md)"

    @classmethod
    def nominal(cls, pga: int = 0) -> Calibration:
        """The datasheet numbers at ADS1115 PGA field ``pga`` (0: +/-6.144 V, the firmware's)."""
        offset, gain = nominal_sensor(pga)
        return cls((offset,) * POUCHES, (gain,) * POUCHES, source=f"nominal at ADS1115 PGA field {pga}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Calibration:
        kwargs: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        try:
            return cls(**kwargs)
        except TypeError as e:
            raise PneumaError(f"calibration: {e}") from e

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
