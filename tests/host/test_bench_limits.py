"""The bench limits: each value from its stated source, worked out here by hand, and the table the
README and the closing note quote."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from pneumarc.bench import limits as L
from pneumarc.bench.analysis import within
from pneumarc.bench.report import Limit


def test_each_limit_is_the_number_its_source_gives() -> None:
    # transducer: 0-30 psi over 0.5-4.5 V, a typical +/-2 % FS accuracy class -> 0.6 psi, 2 %
    assert L.ZERO_OFFSET_NOMINAL.value == pytest.approx(0.6)
    assert L.GAIN_ERROR.value == pytest.approx(2.0) and L.GAIN_ERROR.unit == "%"
    # the paper's table: 0.0044 psi per degree (sealed), the weaker of 0.0044 and 0.0072
    assert L.NOISE_SD.value == 0.0044 and L.NOISE_SD.unit == "psi"
    assert L.DRIFT.value == pytest.approx(2 * 0.0044) and L.DRIFT.unit == "psi/min"  # 2 deg per minute
    # the slope of 10 s of 100 Hz frames at the noise limit: SE = 0.0044 / sqrt(1000 * 10^2 / 12) /s = 0.00289 psi/min
    assert L.drift_se_psi_per_min(0.0044, 10.0) == pytest.approx(0.0044 / math.sqrt(1000 * 100 / 12) * 60)
    assert L.DRIFT.value / L.drift_se_psi_per_min(0.0044, 10.0) == pytest.approx(3.04, abs=0.01)
    # our choice: a twentieth of the paper's 1 psi step between P0 levels (5 % of the lab's 1 psi calibration
    # point), 0.05 / 0.0044 = 11.4 deg of bending at the sealed sensitivity; the fitted zero and the charge the same
    assert L.FIT_RESIDUAL.value == pytest.approx(0.05) and L.ZERO_OFFSET_FITTED.value == pytest.approx(0.05)
    assert L.CHARGE_TOLERANCE.value == pytest.approx(0.05) and L.P0_STEP_PSI == 1.0
    assert "11 deg" in L.FIT_RESIDUAL.source and 0.05 / 0.0044 == pytest.approx(11.4, abs=0.05)
    # half the 1 psi step between the paper's P0 levels
    assert L.LEAK_PRESSURE_OFF.value == 0.5
    assert L.STALE.value == 0


def test_the_nominal_line_is_the_datasheets() -> None:
    # SBAS444D: 6.144 V / 32768 = 187.5 uV per count; 30 psi over 4 V -> 1.40625 mpsi per count; 0.5 V = 2666.67
    assert L.NOMINAL_GAIN_PSI_PER_COUNT == pytest.approx(187.5e-6 * 30 / 4)
    assert L.NOMINAL_OFFSET_COUNTS == pytest.approx(0.5 / 187.5e-6)
    # the noise limit is about three LSBs of the ADS1115's own 1 LSB RMS
    assert L.NOISE_SD.value / 1.40625e-3 == pytest.approx(3.1289, abs=1e-4)


def test_every_limit_says_where_it_comes_from_and_why() -> None:
    names = [r.limit.name for r in L.LIMITS]
    assert len(names) == len(set(names))
    for r in L.LIMITS:
        assert r.limit.source and r.why and r.check
    transducer = [r.limit for r in L.LIMITS if r.limit.source.startswith("transducer")]
    assert transducer and all("typical, not this part's datasheet" in lim.source for lim in transducer)
    assert "SBAS444D" in L.NOISE_SD.source and "paper" in L.NOISE_SD.source
    # the 5 % is ours, not the lab's: no limit that is our choice says it is theirs (or cites another that does)
    for lim in (L.FIT_RESIDUAL, L.ZERO_OFFSET_FITTED, L.CHARGE_TOLERANCE, L.LEAK_PRESSURE_OFF):
        assert lim.source.startswith("ours") and "lab:" not in lim.source, lim
    assert "not theirs" in L.FIT_RESIDUAL.source


def test_the_markdown_table_has_a_row_per_limit() -> None:
    table = L.markdown_table().splitlines()
    assert table[0] == "| check | quantity | limit | source | why |"
    assert len(table) == 2 + len(L.LIMITS)
    assert "| zero | noise SD | 0.0044 psi | paper:" in table[2 + [r.limit for r in L.LIMITS].index(L.NOISE_SD)]
    assert any("| gain | gain error vs nominal | 2 % |" in row for row in table)


def test_the_readme_quotes_the_table_as_it_is() -> None:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    assert L.markdown_table() in readme


@pytest.mark.parametrize(
    ("value", "verdict"),
    [(0.05, "PASS"), (-0.05, "PASS"), (0.0, "PASS"), (0.0500001, "FAIL"), (-0.06, "FAIL"), (math.nan, "FAIL")],
)
def test_a_value_at_the_limit_passes_and_above_it_or_nan_fails(value: float, verdict: str) -> None:
    assert within(value, Limit("x", 0.05, "psi", "a test")) == verdict
