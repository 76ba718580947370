"""The signal-diversity metrics r̄ and PC1 (pneumarc.study.metrics) and tools/check_twin_diversity.py.

The metrics are checked against implementations written here (numpy's corrcoef on signals
z-scored by hand; PC1 from the SVD of the centred data and from the eigenvalues of numpy's
covariance), and against cases whose answers follow from the definitions alone. The check
script's window is driven with made-up trials, the calibration the recorder turns its counts
into psi with is checked with the numbers of shared/calibration.md, and the whole script runs
once, for 20 s, on the native board.
"""

from __future__ import annotations

import doctest
import importlib.util
import math
import re
import subprocess
import sys
from itertools import combinations
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from pneumarc.calibration import Calibration
from pneumarc.errors import PneumaError
from pneumarc.study import metrics
from pneumarc.study.metrics import correlation_matrix, mean_pairwise_correlation, pc1_variance_share
from pneumarc.trial import Trial, TrialPaths

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "tools" / "check_twin_diversity.py"


@pytest.fixture(scope="module")
def tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("check_twin_diversity", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


# --- independent implementations ------------------------------------------------------------
def ref_r_bar(x: np.ndarray) -> float:
    z = (x - x.mean(axis=0)) / x.std(axis=0)
    r = np.corrcoef(z, rowvar=False)
    m = x.shape[1]
    return sum(r[i, j] for i, j in combinations(range(m), 2)) / math.comb(m, 2)


def ref_pc1_svd(x: np.ndarray) -> float:
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    return float(s[0] ** 2 / np.sum(s**2))


def ref_pc1_eig(x: np.ndarray) -> float:
    lam = np.linalg.eigvals(np.cov(x, rowvar=False)).real
    return float(lam.max() / lam.sum())


def mixtures(seed: int, n: int, m: int, sources: int, noise: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    latent = rng.standard_normal((n, sources)).cumsum(axis=0)  # slow, like pressures
    mixing = rng.normal(size=(sources, m))
    offsets = rng.uniform(-5.0, 5.0, size=m)
    return latent @ mixing + offsets + noise * rng.standard_normal((n, m))


MIXTURES = [
    (1, 500, 5, 1, 0.01),
    (2, 2000, 5, 2, 0.1),
    (3, 300, 5, 5, 1.0),
    (4, 1000, 3, 2, 0.5),
    (5, 50, 5, 3, 0.0),
    (6, 18000, 5, 1, 0.05),
]


@pytest.mark.parametrize(("seed", "n", "m", "sources", "noise"), MIXTURES)
def test_metrics_match_independent_implementations(seed: int, n: int, m: int, sources: int, noise: float) -> None:
    x = mixtures(seed, n, m, sources, noise)
    assert mean_pairwise_correlation(x) == pytest.approx(ref_r_bar(x), abs=1e-12)
    assert pc1_variance_share(x) == pytest.approx(ref_pc1_svd(x), abs=1e-12)
    assert pc1_variance_share(x) == pytest.approx(ref_pc1_eig(x), abs=1e-12)
    z = (x - x.mean(axis=0)) / x.std(axis=0)
    assert pc1_variance_share(x, standardize=True) == pytest.approx(ref_pc1_svd(z), abs=1e-12)
    assert np.allclose(correlation_matrix(x), np.corrcoef(x, rowvar=False), atol=1e-12)


# --- analytic cases -------------------------------------------------------------------------
N = 1000
_t = np.arange(N) / N
# Zero-mean, equal-variance and mutually orthogonal over whole periods: uncorrelated exactly.
A, B, C, D = (
    np.sin(2 * np.pi * 3 * _t),
    np.cos(2 * np.pi * 5 * _t),
    np.sin(2 * np.pi * 7 * _t),
    np.cos(2 * np.pi * 11 * _t),
)

# (name, columns, r_bar, PC1 share of the covariance, PC1 share of the correlation matrix),
# the answers worked out by hand from the definitions.
ANALYTIC = [
    # one waveform five times: every r_ij = 1; one mode holds all the variance
    ("identical", [A, A, A, A, A], 1.0, 1.0, 1.0),
    # offsets and positive gains leave z-scores alone; the covariance is still rank one
    ("offset and gain", [A, 2 * A + 1, 0.5 * A - 3, 10 * A, A + 100], 1.0, 1.0, 1.0),
    # one pouch inverted: 6 pairs at +1, 4 at -1 -> (6 - 4) / 10; still one mode
    ("one inverted", [A, A, A, A, -A], 0.2, 1.0, 1.0),
    # one pair identical, the rest uncorrelated: 1 / 10; eigenvalues 2, 1, 1, 1, 0 (var 1/2 each)
    ("one pair", [A, A, B, C, D], 0.1, 0.4, 0.4),
    # the pair at gains 1 and 3: variances 1, 9 in one direction -> 10 of 13; z-scored as before
    ("one pair, unequal gains", [A, 3 * A, B, C, D], 0.1, 10 / 13, 0.4),
    # nothing shared: r_bar 0; equal variance everywhere -> 1/5
    ("orthogonal", [A, B, C, D, np.sin(2 * np.pi * 13 * _t)], 0.0, 0.2, 0.2),
    # two pouches only: r_bar is r_12
    ("two pouches, opposite", [A, -A], -1.0, 1.0, 1.0),
]


@pytest.mark.parametrize(("name", "columns", "r_bar", "pc1", "pc1_z"), ANALYTIC, ids=[c[0] for c in ANALYTIC])
def test_analytic_cases(name: str, columns: list[np.ndarray], r_bar: float, pc1: float, pc1_z: float) -> None:
    x = np.column_stack(columns)
    assert mean_pairwise_correlation(x) == pytest.approx(r_bar, abs=1e-9), name
    assert pc1_variance_share(x) == pytest.approx(pc1, abs=1e-9), name
    assert pc1_variance_share(x, standardize=True) == pytest.approx(pc1_z, abs=1e-9), name


def test_independent_white_noise_is_uncorrelated_and_has_no_leading_mode() -> None:
    n, m = 20_000, 5
    x = np.random.default_rng(20240601).standard_normal((n, m))
    # Under independence each r_ij has standard error 1/sqrt(n) and the C(5,2) of them are
    # uncorrelated, so r_bar has standard error 1/sqrt(10 n) (0.0022 here): allow 4 of them.
    se = 1.0 / math.sqrt(math.comb(m, 2) * n)
    assert abs(mean_pairwise_correlation(x)) < 4 * se
    # The largest eigenvalue of a white sample covariance sits near (1 + sqrt(m/n))^2 times the
    # variance (Marchenko-Pastur edge), so the share is just above 1/5; never below it.
    share = pc1_variance_share(x)
    assert 1 / m <= share < (1 + 3 * math.sqrt(m / n)) ** 2 / m
    assert 1 / m <= pc1_variance_share(x, standardize=True) < (1 + 3 * math.sqrt(m / n)) ** 2 / m


def test_the_docstring_example_holds() -> None:
    # r̄ of (s, 2s + 1, -s): pairs +1, -1, -1 -> -1/3; one mode: PC1 is all of the variance
    run = doctest.testmod(metrics)
    assert run.attempted >= 1 and run.failed == 0


def test_the_share_is_never_below_one_over_the_pouch_count() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        x = rng.standard_normal((rng.integers(3, 40), 5)) * rng.uniform(0.1, 10, size=5)
        assert 0.2 - 1e-12 <= pc1_variance_share(x) <= 1.0
        r = np.corrcoef(x, rowvar=False)[np.triu_indices(5, k=1)]  # numpy's Pearson r, the reference
        assert mean_pairwise_correlation(x) == pytest.approx(r.mean(), abs=1e-12)


@pytest.mark.parametrize(
    ("signals", "message"),
    [
        (A, r"2-D array"),
        (np.column_stack([A]), r"at least 2 pouches"),
        (np.column_stack([A, B])[:2], r"at least 3 samples"),
        (np.column_stack([A, B, np.where(_t < 0.5, C, np.nan)]), r"NaN or inf in pouch\(es\) \[3\]"),
    ],
)
def test_bad_signals_are_refused_naming_the_problem(signals: np.ndarray, message: str) -> None:
    for metric in (mean_pairwise_correlation, pc1_variance_share):
        with pytest.raises(PneumaError, match=message):
            metric(signals)


def test_a_pouch_that_never_moves_has_no_correlation_but_no_variance_either() -> None:
    x = np.column_stack([A, B, np.full(N, 3.0), C, D])
    with pytest.raises(PneumaError, match=r"pouch\(es\) \[3\] .* did not change"):
        mean_pairwise_correlation(x)
    with pytest.raises(PneumaError, match=r"pouch\(es\) \[3\] .* did not change"):
        pc1_variance_share(x, standardize=True)
    # The covariance is defined: four uncorrelated pouches of variance 1/2 and one of 0.
    assert pc1_variance_share(x) == pytest.approx(0.25, abs=1e-12)


# --- the check script, without a rig -----------------------------------------------------------
def test_counts_to_psi_follows_calibration_md() -> None:
    # What the recorder turns the script's counts into psi with (pneumarc.calibration, nominal):
    # shared/calibration.md section 2: 0 psi <-> 0.5 V <-> 2666.7 counts, 30 psi <-> 4.5 V <->
    # 24 000 counts, one count = 1.40625 mpsi; psi = counts * 1.40625e-3 - 3.75.
    cal = Calibration.nominal(0)
    psi = cal.counts_to_psi(np.array([8000 / 3, 24_000, 0, 10_000, 4000]))
    volts = 4000 * 187.5e-6
    assert psi == pytest.approx([0.0, 30.0, -3.75, 10_000 * 1.40625e-3 - 3.75, (volts - 0.5) * 30 / 4], abs=1e-12)
    step = cal.counts_to_psi(np.full(5, 1001.0)) - cal.counts_to_psi(np.full(5, 1000.0))
    assert step == pytest.approx([1.40625e-3] * 5)


def made_up_trial(seconds: float, before: int = 2, after: int = 50, t0_us: int = 1_234_567, rng: int = 0) -> Trial:
    """A recorded trial as the recorder writes one: ``before`` idle rows, ``seconds`` with the
    waveform active, ``after`` idle rows (its 0.5 s after the end), one row per 10 ms. The
    pressures are one sine, scaled and offset per pouch, plus noise."""
    n = before + round(seconds * 100) + after
    k = np.arange(n)
    active = (k >= before) & (k < n - after)
    wave = np.sin(2 * np.pi * 0.1 * k / 100)
    noise = np.random.default_rng(rng).standard_normal((n, 5))
    ticks = {
        "t_s": k / 100,
        "device_time_us": (t0_us + 10_000 * k).astype(float),
        "status": np.where(active, 1.0, 0.0),
        "faults": np.zeros(n),
        **{f"p{i}_psi": 2.0 + i + (i + 1) * wave + 0.1 * noise[:, i - 1] for i in range(1, 6)},
    }
    meta = {
        "format": "pneumarc-trial",
        "complete": True,
        "firmware": {"tick_hz": 100},
        "trial": {"topology": "sealed"},
        "calibration": Calibration.nominal(0).to_dict(),
    }
    return Trial(TrialPaths.of("made_up"), meta, ticks, {})


def changed(trial: Trial, row: int, change: str) -> Trial:
    """``trial`` with one row dropped, repeated, or with a fault, a host timeout or the waveform off."""
    ticks = {name: col.copy() for name, col in trial.ticks.items()}
    if change == "drop":
        ticks = {name: np.delete(col, row) for name, col in ticks.items()}
    elif change == "repeat":
        ticks = {name: np.insert(col, row, col[row]) for name, col in ticks.items()}
        ticks["t_s"][row + 1 :] += 0.01  # the recorder's own clock runs on; the device's repeats
    elif change == "fault":
        ticks["faults"][row] = 1 << 4  # pouch 5 stale
    elif change == "timeout":
        ticks["status"][row] = 1 + 8
    else:
        ticks["status"][row] = 0
    return Trial(trial.paths, trial.meta, ticks, {})


# 30 s active between 2 idle rows and 50: rows 0..3051 at t_s = row / 100. A discard halfway between
# ticks keeps every row from 10.01 s (row 1001) to 30.51 - 10.005 = 20.505 s (row 2050).
DISCARD = 10.005


def test_the_window_drops_the_first_and_last_seconds(tool: ModuleType) -> None:
    assert tool.window(made_up_trial(30.0), DISCARD).tolist() == list(range(1001, 2051))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("drop", r"telemetry not one frame per 10000 us: 20000 us between the rows at 14\.99 s and 15\.01 s"),
        ("repeat", r"telemetry not one frame per 10000 us: 0 us between the rows at 15\.00 s and 15\.01 s"),
        ("fault", r"faults 0x0010 at 15\.00 s"),
        ("timeout", r"host timeout at 15\.00 s"),
        ("inactive", r"waveform inactive at 15\.00 s"),
    ],
)
def test_a_bad_tick_in_the_window_fails_the_trial(tool: ModuleType, change: str, message: str) -> None:
    trial = changed(made_up_trial(30.0), 1500, change)  # 15 s into the file
    with pytest.raises(tool.TrialError, match=message):
        tool.window(trial, DISCARD)


def test_faults_outside_the_window_do_not_matter(tool: ModuleType) -> None:
    trial = made_up_trial(30.0)
    for k in (0, 500, 2800, 3051):  # idle, 5 s in, 28 s in, idle
        trial.ticks["faults"][k] = 1 << 6
    assert len(tool.window(trial, DISCARD)) == 1050


def test_a_trial_that_never_started_fails(tool: ModuleType) -> None:
    idle = made_up_trial(30.0)
    idle.ticks["status"][:] = 0
    with pytest.raises(tool.TrialError, match=r"waveform inactive at 10\.01 s"):
        tool.window(idle, DISCARD)


def test_the_script_reports_r_bar_and_pc1_of_the_window(tool: ModuleType) -> None:
    trial = made_up_trial(30.0)
    result = tool.analyse(trial, DISCARD)
    psi = np.column_stack([trial.ticks[f"p{i}_psi"][1001:2051] for i in range(1, 6)])
    assert (result.ok, result.topology, result.frames) == (True, "sealed", 1050)
    assert result.r_bar == pytest.approx(ref_r_bar(psi), abs=1e-12)
    assert result.pc1_percent == pytest.approx(100 * ref_pc1_svd(psi), abs=1e-10)
    assert result.calibration == "nominal at ADS1115 PGA field 0"


def test_an_incomplete_trial_fails(tool: ModuleType) -> None:
    trial = made_up_trial(30.0)
    trial.meta.update(complete=False, stop_reason="interrupted (Ctrl-C)")
    with pytest.raises(tool.TrialError, match="is incomplete: it stopped early: interrupted"):
        tool.analyse(trial, DISCARD)


def test_a_trial_too_short_for_its_discards_is_a_usage_error(tool: ModuleType, capsys) -> None:
    with pytest.raises(SystemExit) as e:  # the script's main() in this process; the next test runs the script
        tool.main(["--seconds", "20"])
    assert e.value.code == 2
    assert "leaves 0 s after discarding 10 s at each end" in capsys.readouterr().err


# --- the check script on the virtual rig --------------------------------------------------------
ROW = re.compile(r"^(coupled|sealed)\s+(\S+)\s+0\.\d{3} ± 0\.\d{3}\s+(\S+)\s+\S+\s+(\d+)$", re.M)


def test_a_20_s_trial_prints_both_topologies(native: list[str]) -> None:
    run = subprocess.run(
        [sys.executable, str(SCRIPT), "--seconds", "20", "--discard", "5", "--seed", "3"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    rows = {m[1]: m for m in ROW.finditer(run.stdout)}
    assert sorted(rows) == ["coupled", "sealed"], run.stdout
    for topology, row in rows.items():
        r_bar, pc1, frames = float(row[2]), float(row[3]), int(row[4])
        assert math.isfinite(r_bar) and -1.0 <= r_bar <= 1.0, topology
        assert math.isfinite(pc1) and 20.0 <= pc1 <= 100.0, topology  # 1/5 .. all of it
        # 20 s - 2 x 5 s at 100 frames per second, plus what the margins, counted from the file's
        # first and last rows, keep of the recorder's 0.5 s after the end and of its idle rows before
        # the start (a few tenths of a second, as the host's timing falls)
        assert 1000 <= frames <= 1000 + 150, topology
    assert "not the lab's arm" in run.stdout
