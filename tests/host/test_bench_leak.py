"""``host bench leak``: the decay fits on synthetic pressures whose slope and time constant are
worked out by hand here, the verdicts, the settle; on the virtual rig, a pouch leaking at half the
limit's rate passes and one at twice fails, named. The healthy twin's own leak after a charge:
test_bench_charge.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench_helpers import act, bench_sim, failures, run_bench
from pneumarc.bench import leak
from pneumarc.bench import limits as L
from pneumarc.bench.leak import fit_decay, leak_checks, settle_for, trial_loss_pct

N = 6000  # 60 s at 100 Hz, a multiple of 4
DT = 0.01
PATTERN = np.tile([1.0, -1.0, -1.0, 1.0], N // 4)
# +1 -1 -1 +1 is orthogonal to a constant and to t (test_bench_zero.py): a least-squares line through
# line + a * PATTERN is the line itself.
TRIAL_S, LOSS = 200.0, 0.15  # the paper's trial; the share of its charge a pouch may lose in one
TAU_LIMIT_S = -TRIAL_S / math.log(1 - LOSS)  # 1230.6 s: exp(-200 / tau) = 0.85


def test_the_limit_is_15_percent_of_the_charge_over_the_papers_trial() -> None:
    assert TAU_LIMIT_S == pytest.approx(1230.6, abs=0.1)
    assert L.LEAK_TAU.value == 1231 and L.LEAK_TAU.unit == "s" and "paper" in L.LEAK_TAU.source
    # the twin's own, from sim/README.md: sealed 2531..3928 s (5.0-7.6 % per trial), coupled 5780 s (3.4 %)
    for tau in (3928, 3812, 2531, 3744, 2691, 5780):
        assert tau > L.LEAK_TAU.value
    assert trial_loss_pct(2531.0) == pytest.approx(100 * (1 - math.exp(-200 / 2531)))  # 7.60 %
    assert trial_loss_pct(2531.0) == pytest.approx(7.597, abs=1e-3)
    assert trial_loss_pct(math.inf) == 0.0 and math.isnan(trial_loss_pct(math.nan))
    # at the limit a 2 psi pouch loses 2 / 1231 psi/s: 0.0975 psi/min
    assert leak.limit_rate_psi_per_min(2.0) == pytest.approx(2 / 1231 * 60)


def test_the_default_settle_lets_the_coupled_columns_fast_relaxation_fade_below_a_tenth_of_the_limit() -> None:
    # 11.5 % of the charge (the twin's at 1 psi) with an 18.5 s time constant (about its 18.46 s at 3 psi)
    # from 1.5 s after the seal: its rate 0.115 / 18.5 * exp(-(t - 1.5) / 18.5) of the charge per second
    # is 0.1 / 1231 at t = 1.5 + 18.5 * ln(0.115 * 1231 / 1.85)
    expected = 1.5 + 18.5 * math.log(0.115 * 1231 / (18.5 * 0.1))
    assert expected == pytest.approx(81.75, abs=0.01)
    assert settle_for(0.115, 18.5, 1.5, 1231, 0.1) == pytest.approx(expected)
    assert leak.DEFAULT_SETTLE_S == 82


def test_a_straight_decay_gives_its_slope_as_the_rate_and_the_mean_over_it_as_the_time_constant() -> None:
    t = np.arange(N) * DT
    psi = 2.0 - 0.001 * t + 0.003 * PATTERN  # 0.06 psi/min; noise orthogonal to the line
    d = fit_decay("P2", t, psi)
    assert d.rate_psi_per_min == pytest.approx(0.06)
    assert d.start_psi == pytest.approx(2.0) and d.end_psi == pytest.approx(2.0 - 0.001 * t[-1])
    mean = 2.0 - 0.001 * t.mean()  # 1.970005 psi
    assert d.mean_psi == pytest.approx(mean)
    assert d.tau_from_rate_s == pytest.approx(mean / 0.001)  # 1970 s
    # the SE of the slope: SD about the line (n - 2 dof) over sqrt(sum (t - mean)^2)
    sd = 0.003 * math.sqrt(N / (N - 2))
    sxx = DT**2 * N * (N**2 - 1) / 12
    assert d.rate_se_psi_per_min == pytest.approx(sd / math.sqrt(sxx) * 60)
    # log of a straight line is not straight, but over 3 % of decay its slope is the rate over the mean
    assert d.tau_s == pytest.approx(mean / 0.001, rel=2e-3)


def test_an_exponential_decay_gives_its_time_constant_from_the_log() -> None:
    t = np.arange(N) * DT
    psi = 3.0 * np.exp(-t / 1000.0 + 0.001 * PATTERN)  # noise in the log, orthogonal to the line
    d = fit_decay("P4", t, psi)
    assert d.tau_s == pytest.approx(1000.0)
    assert d.trial_loss_pct == pytest.approx(100 * (1 - math.exp(-0.2)))  # 18.13 %: over 15 %
    assert d.trial_loss_pct == pytest.approx(18.127, abs=1e-3)
    # the rate of 3 * exp(-t / 1000) is 3 / 1000 * exp(-t / 1000) psi/s: 0.18 psi/min at t = 0,
    # 0.1747 at the middle of the minute (t = 30 s); the line through the curve has about the middle's
    assert d.rate_psi_per_min == pytest.approx(0.18 * math.exp(-0.03), rel=2e-3)


def test_stale_frames_are_left_out_and_a_pouch_with_none_fresh_has_no_fit() -> None:
    t = np.arange(N) * DT
    psi = 2.0 * np.exp(-t / 3000.0)
    stale = np.zeros(N, dtype=bool)
    stale[1000:1400] = True
    bad = psi.copy()
    bad[1000:1400] = 9.0  # what a stale pouch repeats is not its reading
    d = fit_decay("P1", t, bad, stale)
    assert d.stale_frames == 400 and d.tau_s == pytest.approx(3000.0)
    none = fit_decay("P5", t, psi, np.ones(N, dtype=bool))
    assert math.isnan(none.tau_s) and math.isnan(none.rate_psi_per_min)


def test_a_pressure_that_does_not_fall_has_no_time_constant_and_passes() -> None:
    t = np.arange(N) * DT
    d = fit_decay("P1", t, 2.0 + 0.002 * PATTERN)
    assert d.rate_psi_per_min == pytest.approx(0.0, abs=1e-12) and d.tau_s == math.inf
    assert d.trial_loss_pct == 0.0


def test_the_verdicts_name_the_pouch_under_the_limit_and_one_not_charged() -> None:
    t = np.arange(N) * DT
    taus = [3928.0, 2 * TAU_LIMIT_S, 600.0, 2531.0, 3000.0]  # P3 at about twice the limit's rate
    decays = [fit_decay(f"P{i + 1}", t, 2.0 * np.exp(-t / tau)) for i, tau in enumerate(taus)]
    decays[4] = fit_decay("P5", t, 0.2 * np.exp(-t / 3000.0))  # P5 at 0.2 psi: vented, not charged
    checks = leak_checks(decays)
    failed = {(c.subject, c.quantity) for c in checks if c.verdict == "FAIL"}
    assert failed == {
        ("P3", "leak rate"),
        ("P3", "time constant"),
        ("P5", "charge"),
        ("P5", "leak rate"),
        ("P5", "time constant"),
    }
    p3 = next(c for c in checks if c.subject == "P3" and c.quantity == "time constant")
    assert p3.value == pytest.approx(600.0) and p3.limit == L.LEAK_TAU
    loss = 100 * (1 - math.exp(-TRIAL_S / 600.0))  # 28.35 %
    assert f"{loss:.1f} % of its charge" in p3.note
    p2 = next(c for c in checks if c.subject == "P2" and c.quantity == "time constant")
    assert p2.verdict == "PASS" and "7.8 %" in p2.note  # 1 - exp(-100 / 1230.6) = 0.0781


def slope_se(a: float) -> float:
    """The slope's standard error (psi/s) of a line + a * PATTERN over the N frames: the residuals are
    a * PATTERN, their SD (n - 2 dof) a * sqrt(N / (N - 2)), over sqrt(sum (t - mean t)^2)."""
    return a * math.sqrt(N / (N - 2)) / math.sqrt(DT**2 * N * (N**2 - 1) / 12)


def verdicts(checks: list, pouch: str) -> dict[str, str]:
    return {c.quantity: c.verdict for c in checks if c.subject == pouch}


def test_a_pressure_that_rises_by_more_than_three_standard_errors_fails_as_not_sealed() -> None:
    t = np.arange(N) * DT
    a = 0.003
    se = slope_se(a)  # 2.24e-6 psi/s: 3 mpsi of noise over 60 s of 100 Hz frames
    rising = fit_decay("P2", t, 2.0 + 4 * se * t + a * PATTERN)  # 4 standard errors up
    assert rising.rate_psi_per_min == pytest.approx(-4 * se * 60) and rising.tau_s == math.inf
    assert rising.rate_se_psi_per_min == pytest.approx(se * 60) and rising.rising
    within_noise = fit_decay("P3", t, 2.0 + 2 * se * t + a * PATTERN)  # 2 standard errors: noise can do that
    flat = fit_decay("P4", t, 2.0 + a * PATTERN)
    assert not within_noise.rising and not flat.rising
    checks = leak_checks([rising, within_noise, flat])
    assert verdicts(checks, "P2") == {
        "stale frames": "PASS",
        "charge": "PASS",
        "leak rate": "FAIL",
        "time constant": "FAIL",
    }
    note = next(c.note for c in checks if c.subject == "P2" and c.quantity == "time constant")
    assert note.startswith("rising: the column is not sealed, or still on its source")
    for pouch in ("P3", "P4"):  # a sealed column that keeps its charge
        assert set(verdicts(checks, pouch).values()) == {"PASS"}


def test_with_pressure_given_a_pouch_more_than_half_a_p0_step_from_it_fails_its_charge() -> None:
    # the paper's P0 levels are 1 psi apart (1, 2, 3): more than 0.5 psi off, the column is nearer another
    assert L.LEAK_PRESSURE_OFF.value == 0.5 and L.LEAK_PRESSURE_OFF.unit == "psi"
    # a healthy coupled column after a charge at 3 psi: 0.05 psi under P0 (the charge tolerance), its
    # relaxation (5.9 % of 3 psi) and the twin's coupled leak (tau 5780 s) to the middle of the default
    # span, 82 s + 30 s: 0.285 psi under, inside 0.5 and outside four charge tolerances (0.2)
    healthy_off = 0.05 + 0.059 * 3 + 3 * (1 - math.exp(-112 / 5780))
    assert healthy_off == pytest.approx(0.285, abs=0.001) and 0.2 < healthy_off < L.LEAK_PRESSURE_OFF.value
    t = np.arange(N) * DT
    decays = [
        fit_decay(f"P{i + 1}", t, np.full(N, mean) + 0.002 * PATTERN)
        for i, mean in enumerate([2.0, 2.45, 1.55, 2.6, 1.3])
    ]
    checks = leak_checks(decays, 2.0)
    charge = {c.subject: c for c in checks if c.quantity == "charge"}
    assert {p: c.verdict for p, c in charge.items()} == {
        "P1": "PASS",
        "P2": "PASS",
        "P3": "PASS",
        "P4": "FAIL",
        "P5": "FAIL",
    }
    assert charge["P4"].limit == L.LEAK_PRESSURE_OFF and "+0.600 psi from --pressure 2" in charge["P4"].note
    assert "-0.700 psi from --pressure 2" in charge["P5"].note
    assert {c.subject for c in checks if c.verdict == "FAIL"} == {"P4", "P5"}  # their decays are judged as ever
    # without --pressure only the charge itself is judged
    assert all(c.verdict == "PASS" for c in leak_checks(decays))


# --- on the virtual rig (native board, an EEPROM file of its own) ------------------------------
RIG_ARGS = ("--settle", "2", "--seconds", "10")  # a sealed column relaxes from 1.5 s after the seal


@pytest.mark.parametrize(
    ("tau_s", "failed"),
    [
        (round(2 * TAU_LIMIT_S), set()),  # half the limit's rate: 2461 s
        (round(TAU_LIMIT_S / 2), {("P3", "leak rate"), ("P3", "time constant")}),  # twice: 615 s
    ],
)
def test_a_leak_passes_at_half_the_limit_rate_and_fails_naming_its_pouch_at_twice(
    native: list[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tau_s: int,
    failed: set,
) -> None:
    prompts: list[str] = []
    with bench_sim(tmp_path, "--leak", f"3:{tau_s}") as sim:

        def operator(prompt: str) -> str:
            prompts.append(prompt)
            act(sim, "charge 2.5")
            act(sim, "seal")
            return ""

        monkeypatch.setattr("pneumarc.bench.operator.scripted", operator)
        code, report = run_bench("leak", sim, tmp_path / "bench", "--pressure", "2.5", *RIG_ARGS)
    out = capsys.readouterr().out
    assert prompts == [leak.prompt(2.5)]
    assert failures(report) == failed
    data = {p["pouch"]: p for p in report["data"]["pouches"]}
    assert data["P3"]["tau_s"] == pytest.approx(tau_s, rel=0.1)
    assert data["P3"]["mean_psi"] == pytest.approx(2.5, abs=0.05)
    # psi/min: 2.5 psi / tau, per minute
    assert data["P3"]["rate_psi_per_min"] == pytest.approx(2.5 / tau_s * 60, rel=0.1)
    assert report["data"]["pressure_psi"] == 2.5 and abs(report["data"]["frames"] - 1000) <= 2
    assert list((tmp_path / "bench").rglob("*_leak.png"))
    if failed:
        assert code == 1 and out.splitlines()[-1] == "bench leak: FAIL (2 of 20 checks: P3)"
    else:
        assert code == 0 and out.splitlines()[-1] == "bench leak: PASS (20 checks)"
