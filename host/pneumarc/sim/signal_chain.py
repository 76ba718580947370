"""The rig's analog chain as the virtual rig models it, from ``shared/calibration.md``.

DAC code -> commanded pressure (:func:`dac_code_to_psi`) and pouch pressure -> ADS1115 input
(:func:`pouch_inputs_uv`), at the documented defaults or with a transducer's injected offset and
gain error (:class:`SensorFault`, ``host sim --sensor-offset/--sensor-gain``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

# --- regulators (shared/calibration.md section 1, regulator.h defaults) ---------------------
DAC_UNWRITTEN = 0xFFFF  # board protocol: the MCP4725 has not been written since its reset
DAC_MAX_CODE = 4095
REGULATOR_GAIN_MILLICODES_PER_PSI = 136_500  # kDefaultGainMilliCodesPerPsi
REGULATOR_OFFSET_MILLICODES = 0  # kDefaultOffsetMilliCodes

# --- transducers and ADC (shared/calibration.md section 2) ---------------------------------
TRANSDUCER_SPAN_PSI = 30.0
TRANSDUCER_ZERO_V = 0.5  # output at 0 psi (10 % of the 5 V supply)
TRANSDUCER_FULL_V = 4.5  # output at 30 psi (90 %)
SUPPLY_V = 5.0  # the output cannot leave the rails
ADS1115_LSB_UV = 187.5  # PGA +/-6.144 V: 6.144 V / 2^15 (TI SBAS444D 9.3.3)

ADC_INPUTS = 8  # P message: ADS1115 #0 AIN0..3, ADS1115 #1 AIN0..3
# kDefaultPouchMap, as the info frame encodes it: (adc index << 4) | channel, for P1..P5.
DEFAULT_POUCH_MAP: tuple[int, ...] = (0x00, 0x01, 0x02, 0x03, 0x10)


def dac_code_to_psi(
    code: int,
    offset_millicodes: int = REGULATOR_OFFSET_MILLICODES,
    gain_millicodes_per_psi: int = REGULATOR_GAIN_MILLICODES_PER_PSI,
) -> float:
    """Commanded pressure (psi) of a regulator whose MCP4725 holds ``code``.

    ``0xFFFF`` (never written) and anything at or below the zero-pressure code give 0 psi.

    The regulators of segments 2, 3, 4: the inverse of the firmware's code formula,
    ``p_psi = (code - offset) / gain`` with offset 0 codes and gain 136.5 codes/psi (4095 codes
    over 30 psi). A code of ``0xFFFF`` is what the board reports for an MCP4725 that has not been
    written since power-up: the regulator then sees 0 V, 0 psi.

    >>> dac_code_to_psi(1365), dac_code_to_psi(0xFFFF)
    (10.0, 0.0)
    """
    if code == DAC_UNWRITTEN:
        return 0.0
    if not 0 <= code <= DAC_MAX_CODE:
        raise ValueError(f"expected an MCP4725 code 0..{DAC_MAX_CODE} or 0xFFFF, got {code}")
    psi = (code * 1000 - offset_millicodes) / gain_millicodes_per_psi
    return psi if psi > 0.0 else 0.0


@dataclass(frozen=True)
class SensorFault:
    """A transducer that reads wrong: ``V = 0.5 V + (gain * psi + offset_psi) * 4 V / 30 psi``.

    ``offset_psi`` shifts its output line by that many psi (4 V / 30 psi each); ``gain`` scales its
    span about the 0.5 V zero. The default is a healthy transducer.
    """

    offset_psi: float = 0.0
    gain: float = 1.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.offset_psi):
            raise ValueError(f"a sensor offset is a finite number of psi, got {self.offset_psi}")
        if not (self.gain >= 0.0 and math.isfinite(self.gain)):
            raise ValueError(f"a sensor gain is a finite factor of 0 or more, got {self.gain}")


HEALTHY = SensorFault()


def pressure_to_volts(psi: float, fault: SensorFault = HEALTHY) -> float:
    """Transducer output (V) at gauge pressure ``psi``: the 0.5-4.5 V line, held in 0..5 V.

    Pouches P1..P5 (pressure -> transducer volts -> ADS1115 input): a 0-30 psi ratiometric
    transducer on a 5 V supply, ``V = 0.5 V + psi * 4 V / 30 psi``, held between
    the supply rails (0 V and 5 V). The board process turns microvolts into counts as the
    ADS1115 does (``round(uV / 187.5)`` at PGA +/-6.144 V), so this module stops at microvolts.
    A :class:`SensorFault` reads ``fault.gain * psi + fault.offset_psi`` instead of ``psi``.
    """
    if fault is not HEALTHY:
        psi = fault.gain * psi + fault.offset_psi
    volts = TRANSDUCER_ZERO_V + psi * (TRANSDUCER_FULL_V - TRANSDUCER_ZERO_V) / TRANSDUCER_SPAN_PSI
    if volts < 0.0:
        return 0.0
    return volts if volts < SUPPLY_V else SUPPLY_V


def pressure_to_microvolts(psi: float, fault: SensorFault = HEALTHY) -> int:
    """Transducer output in whole microvolts, as the ``P`` message carries it."""
    return int(round(pressure_to_volts(psi, fault) * 1e6))


def pouch_inputs_uv(
    pouch_psi: Sequence[float],
    pouch_map: Sequence[int] = DEFAULT_POUCH_MAP,
    faults: Mapping[int, SensorFault] | None = None,
) -> list[int]:
    """The eight ADS1115 inputs (uV) for pouch pressures P1..P5 wired as ``pouch_map`` says.

    The pouch map says which ADS1115 input each pouch drives: P1..P4 on ADS1115 #0 AIN0..AIN3,
    P5 on ADS1115 #1 AIN0 (``firmware_config.h``: ``kDefaultPouchMap``; the info frame's
    ``pouch_map`` encodes each entry as ``adc_index << 4 | channel``). The board protocol's ``P``
    message carries eight inputs, ADS1115 #0 AIN0..3 then #1 AIN0..3; unused inputs sit at 0 V.
    ``faults`` maps a pouch number (1..5) to its transducer's :class:`SensorFault`.
    """
    if len(pouch_psi) != len(pouch_map):
        raise ValueError(f"expected {len(pouch_map)} pouch pressures (P1..P{len(pouch_map)}), got {len(pouch_psi)}")
    inputs = [0] * ADC_INPUTS
    for pouch, (psi, entry) in enumerate(zip(pouch_psi, pouch_map, strict=True), start=1):
        adc, channel = entry >> 4, entry & 0x0F
        if adc > 1 or channel > 3:
            raise ValueError(f"pouch map entry 0x{entry:02X}: expected ADS1115 0..1, AIN 0..3")
        fault = faults.get(pouch, HEALTHY) if faults else HEALTHY
        inputs[adc * 4 + channel] = pressure_to_microvolts(psi, fault)
    return inputs
