"""``host bench gain``: the fit on points whose line and residuals are worked out by hand here;
the prompts and their parsing; on the virtual rig, a healthy sensor and gains at half and twice the limit."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from pneumarc.bench import limits as L
from pneumarc.bench.analysis import GainPoint, average_point, fit_gain, fitted_calibration, gain_checks
from pneumarc.bench.gain import check_arguments, parse_reading, psi_list
from pneumarc.calibration import Calibration
from pneumarc.errors import PneumaError

LSB_PSI = 187.5e-6 * 30 / 4  # 1.40625 mpsi per count
ZERO_COUNTS = 0.5 / 187.5e-6  # 2666.67 counts
READINGS = (0.0, 1.0, 2.0, 3.0)


def counts_for(readings: tuple[float, ...], gain: float, offset: float) -> list[float]:
    """The counts of a sensor with psi = gain * (counts - offset) at each reading."""
    return [offset + r / gain for r in readings]


def points(readings: tuple[float, ...], per_pouch: list[list[float]]) -> list[GainPoint]:
    return [GainPoint(r, r, 100, tuple(c[k] for c in per_pouch), (1.0,) * 5, (0,) * 5) for k, r in enumerate(readings)]


def test_an_exact_line_is_recovered_with_its_gain_error() -> None:
    gain, offset = LSB_PSI * 1.03, ZERO_COUNTS + 12.0
    fit = fit_gain("P2", READINGS, counts_for(READINGS, gain, offset))
    assert fit.ok
    assert fit.gain_psi_per_count == pytest.approx(gain, rel=1e-9)
    assert fit.offset_counts == pytest.approx(offset, abs=1e-6)
    assert fit.gain_error_pct == pytest.approx(3.0, abs=1e-7)
    assert fit.zero_vs_nominal_psi == pytest.approx(12.0 * LSB_PSI, abs=1e-9)
    assert fit.max_residual_psi == pytest.approx(0.0, abs=1e-9)


def test_residuals_orthogonal_to_the_line_come_back_as_they_were_added() -> None:
    # Equally spaced counts; the deviations +e, -e, -e, +e sum to 0 and to 0 against the counts'
    # positions 0..3 (0 - 1 - 2 + 3), so the least-squares line is the sensor's and the residuals are them.
    gain, offset = LSB_PSI, ZERO_COUNTS
    counts = counts_for(READINGS, gain, offset)
    e = 0.08
    readings = tuple(r + d for r, d in zip(READINGS, (e, -e, -e, e), strict=True))
    fit = fit_gain("P1", readings, counts)
    assert fit.gain_psi_per_count == pytest.approx(gain, rel=1e-9)
    assert fit.residuals_psi == pytest.approx((e, -e, -e, e), abs=1e-9)
    assert fit.max_residual_psi == pytest.approx(e)


def test_verdicts_name_the_pouch_with_a_gain_or_a_residual_over_its_limit() -> None:
    per_pouch = [counts_for(READINGS, LSB_PSI, ZERO_COUNTS) for _ in range(5)]
    per_pouch[1] = counts_for(READINGS, LSB_PSI * 1.01, ZERO_COUNTS)  # half the 2 % limit
    per_pouch[2] = counts_for(READINGS, LSB_PSI * 1.04, ZERO_COUNTS)  # twice it
    per_pouch[4] = counts_for(READINGS, LSB_PSI, ZERO_COUNTS + 1.2 / LSB_PSI)  # zero 1.2 psi off: twice 0.6
    pts = points(READINGS, per_pouch)
    wobble = (0.1, -0.1, -0.1, 0.1)  # residuals of 0.1 psi on P4 only: twice the 0.05 psi limit
    fits = [fit_gain(f"P{i + 1}", READINGS, [p.mean_counts[i] for p in pts]) for i in range(5)]
    fits[3] = fit_gain("P4", tuple(r + w for r, w in zip(READINGS, wobble, strict=True)), per_pouch[3])
    checks = gain_checks(pts, fits, None)
    failed = {(c.subject, c.quantity) for c in checks if c.verdict == "FAIL"}
    assert failed == {("P3", "gain error"), ("P5", "fitted zero"), ("P4", "fit residual")}
    p2 = next(c for c in checks if c.subject == "P2" and c.quantity == "gain error")
    assert p2.verdict == "PASS" and p2.value == pytest.approx(1.0, abs=1e-7) and p2.limit == L.GAIN_ERROR


def test_two_readings_skip_the_residual_and_flat_counts_fail() -> None:
    two = (0.0, 2.0)
    per_pouch = [counts_for(two, LSB_PSI, ZERO_COUNTS) for _ in range(5)]
    per_pouch[0] = [3000.0, 3000.0]  # a sensor that did not see the pressure
    pts = points(two, per_pouch)
    fits = [fit_gain(f"P{i + 1}", two, per_pouch[i]) for i in range(5)]
    checks = gain_checks(pts, fits, None)
    assert {c.verdict for c in checks if c.quantity == "fit residual" and c.subject != "P1"} == {"SKIP"}
    failed = [c for c in checks if c.verdict == "FAIL"]
    assert {c.subject for c in failed} == {"P1"} and all(
        isinstance(c.value, float) and math.isnan(c.value) for c in failed
    )


def test_a_stored_fit_is_compared_in_the_note() -> None:
    stored = Calibration.nominal().with_channel(0, ZERO_COUNTS, LSB_PSI * 1.005)
    per_pouch = [counts_for(READINGS, LSB_PSI * 1.015, ZERO_COUNTS) for _ in range(5)]
    pts = points(READINGS, per_pouch)
    fits = [fit_gain(f"P{i + 1}", READINGS, per_pouch[i]) for i in range(5)]
    notes = [c.note for c in gain_checks(pts, fits, stored) if c.quantity == "gain error"]
    assert f"{(1.015 / 1.005 - 1) * 100:+.2f} % vs the stored fit" in notes[0]  # +1.00 %
    assert "stored" not in notes[1]


def test_a_point_averages_the_fresh_frames_only() -> None:
    counts = np.tile(np.array([[3000.0, 3100.0, 3200.0, 3300.0, 3400.0]]), (10, 1))
    counts[:, 2] = [3200, 3202] * 5  # mean 3201, SD (ddof 1) sqrt(10 / 9)
    stale = np.zeros_like(counts, dtype=bool)
    stale[:4, 0] = True
    counts[:4, 0] = 0.0
    stale[:, 4] = True
    p = average_point(1.0, 1.02, counts, stale)
    assert p.mean_counts[0] == 3000.0 and p.stale_frames == (4, 0, 0, 0, 10)
    assert p.mean_counts[2] == pytest.approx(3201.0) and p.sd_counts[2] == pytest.approx(math.sqrt(10 / 9))
    assert math.isnan(p.mean_counts[4])


def test_the_fit_goes_into_the_record_in_its_units() -> None:
    gain, offset = 1.41e-3, 2680.1234
    fits = [fit_gain(f"P{i + 1}", READINGS, counts_for(READINGS, gain, offset)) for i in range(5)]
    cal = fitted_calibration(Calibration.nominal(), fits, "bench gain fit")
    assert cal.fitted == (True,) * 5 + (False,) * 3 and cal.source == "bench gain fit"
    record = cal.to_record()
    assert record[0] == (2680123, 1410000)  # milli-counts, nano-psi per count (eeprom_layout.md)
    assert record[5][1] == 0  # segment sensors: not fitted


def test_readings_and_lists_parse_or_say_what_they_expected() -> None:
    assert parse_reading(" 1.02 ") == 1.02 and parse_reading("2.5 psi") == 2.5 and parse_reading("-0.01") == -0.01
    with pytest.raises(PneumaError, match="expected the gauge reading in psi, got 'abc'"):
        parse_reading("abc")
    assert psi_list("0,1,2,3") == (0.0, 1.0, 2.0, 3.0)
    with pytest.raises(argparse.ArgumentTypeError):
        psi_list("1,x")
    with pytest.raises(PneumaError, match="two set points or more"):
        check_arguments(argparse.Namespace(points=(1.0, 1.0), readings=None))
    with pytest.raises(PneumaError, match="3 readings for 4 --points"):
        check_arguments(argparse.Namespace(points=READINGS, readings=(0.0, 1.0, 2.0)))
