"""``host study`` end to end on trial files, its aggregates against scipy and numpy, its bad inputs.

- The per-trial numbers: NMSE is ``host train``'s on that trial alone; r̄, CCC, PC1 and PR are
  recomputed here from the CSV as pandas reads it (the rows between the 10 s margins, psi).
- The aggregates: on made-up per-trial results (so every value is known), the paired Wilcoxon
  of matched coupled/sealed trials, Kruskal-Wallis over waveforms, Spearman, and the p_max pairs
  equal scipy.stats on the same numbers; Table 2's medians and mean ± SD equal numpy's.
- Table 2 shows the paper's numbers as the paper prints them (written here from its Table 2).
- Bad input, each one line on stderr and exit 2 with nothing written or replaced: an incomplete
  trial, trials of mixed sampling rates or sensor maps, a trial too short for the margins and
  lags, an existing report. A trial without ground truth is listed and left out of NMSE only.
"""

from __future__ import annotations

import contextlib
import io
import json
from itertools import combinations
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.stats as st

from pneumarc.cli import main
from pneumarc.study.ablation import all_subsets
from pneumarc.study.aggregation import aggregate, run_study
from pneumarc.study.per_trial import TrialResult
from pneumarc.study.regression import SubsetScore
from pneumarc.study.report import table2
from pneumarc.train import train
from pneumarc.train.synthetic import synthetic_trial, write_trial
from pneumarc.trial import read_trial

WIRING = ["ADS1115 #0 AIN0", "ADS1115 #0 AIN1", "ADS1115 #0 AIN2", "ADS1115 #0 AIN3", "ADS1115 #1 AIN0"]


def write(
    folder: Path,
    name: str,
    seconds: float = 45.0,
    seed: int = 0,
    *,
    topology: str = "sealed",
    p0: float = 1.0,
    waveform: str = "circular",
    pmax: float = 10.0,
    tick_hz: int = 100,
    wiring: list[str] | None = None,
    truth: bool = True,
) -> Path:
    t = synthetic_trial(folder / name, seconds, seed, p0_psi=p0, pmax_psi=pmax, arm=seed)
    ts = t.ticks["t_s"]
    for seg, ph in ((2, 0.0), (3, 2 * np.pi / 3), (4, 4 * np.pi / 3)):
        t.ticks[f"p_cmd_{seg}_psi"] = pmax / 2 * (1 + np.sin(2 * np.pi * 0.1 * ts + ph))
    if not truth:
        t.ticks["theta_deg"] = np.full(len(ts), np.nan)
        t.ticks["mocap_valid"] = np.zeros(len(ts))
    t.meta["trial"] = {
        "topology": topology,
        "p0_psi": p0,
        "waveform": waveform,
        "pmax_psi": pmax,
        "period_s": 10.0,
        "duration_s": seconds,
    }
    t.meta["source"] = {"kind": "record"}
    t.meta["firmware"] = {"tick_hz": tick_hz, "pouch_wiring": wiring or WIRING}
    write_trial(folder / name, t)
    return folder / name


def run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("study")
    i = 0
    for topology in ("coupled", "sealed"):
        for waveform in ("axial", "circular"):
            for pmax in (5.0, 10.0):
                write(
                    folder, f"{topology}_{waveform}_{pmax:g}", seed=i, topology=topology, waveform=waveform, pmax=pmax
                )
                i += 1
    return folder


def test_host_study_writes_the_report(campaign: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    code, stdout, stderr = run(["study", str(campaign), "--out", str(out)])
    assert code == 0, stderr
    print("\n" + stdout)
    for printed in (
        "0.842",
        "0.148",
        "5.1 ± 5.1",
        "22.9 ± 6.5",
        "0.992 ± 0.005",
        "0.931 ± 0.055",
        "0.902 ± 0.060",
        "0.112 ± 0.060",
        "0.0072 ± 0.0012",
        "0.0044 ± 0.0015",
    ):  # the paper's Table 2
        assert printed in stdout
    assert "coupled (n=4)" in stdout and "sealed (n=4)" in stdout
    assert "{P5}, {P2, P5}, {P2, P3, P5}, {P1, P2, P3, P5}, {P1, P2, P3, P4, P5}" in stdout  # the paper's subsets
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "fig2_performance.png",
        "fig3_diversity.png",
        "fig4_regime.png",
        "fig5_ablation.png",
        "report.md",
        "study.json",
        "trials.csv",
    ]
    doc = json.loads((out / "study.json").read_text())
    import pandas as pd

    table = pd.read_csv(out / "trials.csv")  # every trial's numbers, for a spreadsheet
    assert len(table) == 8 and set(table["topology"]) == {"coupled", "sealed"}
    by_name = {t["name"]: t for t in doc["trials"]}
    for row in table.itertuples():
        assert row.r_bar == pytest.approx(by_name[row.trial]["r_bar"], rel=1e-9)
    assert len(doc["trials"]) == 8 and doc["format"] == "pneumarc-study"
    report = (out / "report.md").read_text()
    for section in ("## Table 2", "## Sec. 4.1", "## Sec. 4.2", "## Sec. 4.3", "## Every trial"):
        assert section in report
    code, _, stderr = run(["study", str(campaign), "--out", str(out)])
    assert code == 2 and "exists" in stderr and "--overwrite" in stderr and stderr.count("\n") == 1


def test_per_trial_numbers_against_independent_ones(campaign: Path) -> None:
    path = campaign / "sealed_circular_10"
    result = run_study([path]).trials[0]
    assert result.nmse == pytest.approx(train([path], quantise_model=False).metrics["nmse_test_float"], rel=1e-12)
    df = pd.read_csv(f"{path}.csv")
    t = df["t_s"] - df["t_s"].iloc[0]
    x = df[(t >= 10) & (t <= t.iloc[-1] - 10)][[f"p{i}_psi" for i in range(1, 6)]].to_numpy()
    r = np.corrcoef(x, rowvar=False)
    assert result.r_bar == pytest.approx(np.mean([r[i, j] for i, j in combinations(range(5), 2)]), abs=1e-12)
    cccs = []
    for i, j in combinations(range(5), 2):
        a, b = x[:, i], x[:, j]
        cccs.append(2 * np.mean((a - a.mean()) * (b - b.mean())) / (a.var() + b.var() + (a.mean() - b.mean()) ** 2))
    assert result.ccc == pytest.approx(np.mean(cccs), abs=1e-12)
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False) ** 2
    assert result.pc1 == pytest.approx(s[0] / s.sum(), abs=1e-12)
    assert result.pr == pytest.approx(s.sum() ** 2 / np.sum(s**2), rel=1e-10)
    assert result.inputs == (2, 3, 4)
    axial = run_study([campaign / "sealed_axial_10"]).trials[0]
    assert axial.inputs == (3,), "the axial waveform drives segment 3 alone: MC's input (the paper)"


def fake(
    name: str,
    topology: str,
    waveform: str,
    p0: float,
    pmax: float,
    nmse: float,
    r_bar: float,
    pr: float,
    bending: float,
) -> TrialResult:
    settings = {"topology": topology, "waveform": waveform, "p0_psi": p0, "pmax_psi": pmax}
    subsets = [SubsetScore(s, nmse + 0.01 * len(s), 1.0) for s in all_subsets()]
    return TrialResult(
        name,
        settings,
        "record",
        "counts",
        1000,
        nmse,
        10 * r_bar,
        r_bar,
        r_bar / 2,
        0.9,
        pr,
        0.01,
        0.005,
        bending,
        (2, 3, 4),
        700,
        300,
        subsets,
    )


def test_aggregates_against_scipy_and_numpy() -> None:
    rng = np.random.default_rng(40)
    rows = []
    for topology in ("sealed", "coupled"):  # listed sealed first: pairing must go by settings, not order
        for waveform in ("triangular", "axial", "circular"):
            for p0 in (1.0, 2.0, 3.0):
                for pmax in (10.0, 5.0):
                    rows.append(
                        (
                            topology,
                            waveform,
                            p0,
                            pmax,
                            float(rng.uniform(0, 1)),
                            float(rng.uniform(0.9, 1)),
                            float(rng.uniform(1, 2)),
                            float(rng.uniform(1, 3)),
                        )
                    )
    results = [fake(f"t{i}", *r) for i, r in enumerate(rows)]
    study = aggregate(results[::-1])
    by = {(r[0], r[1], r[2], r[3]): r for r in rows}
    keys = sorted({k[1:] for k in by})
    coupled = [by[("coupled", *k)][4] for k in keys]
    sealed = [by[("sealed", *k)][4] for k in keys]
    t = study.aggregates["topology"]
    assert t["wilcoxon_nmse"]["pairs"] == 18
    assert t["wilcoxon_nmse"]["p"] == pytest.approx(st.wilcoxon(coupled, sealed).pvalue, rel=1e-9)
    for topology in ("coupled", "sealed"):
        groups = [[r[4] for r in rows if r[0] == topology and r[1] == w] for w in ("axial", "circular", "triangular")]
        assert t["kruskal_waveform"][topology]["p"] == pytest.approx(st.kruskal(*groups).pvalue, rel=1e-10)
        lo = [by[(topology, w, p0, 5.0)] for w, p0, _ in keys if _ == 5.0]
        hi = [by[(topology, w, p0, 10.0)] for w, p0, _ in keys if _ == 5.0]
        pm = study.aggregates["regime"]["pmax"][topology]
        assert pm["bending_sd_deg"]["p"] == pytest.approx(st.wilcoxon([r[7] for r in lo], [r[7] for r in hi]).pvalue)
        assert pm["nmse"]["p"] == pytest.approx(st.wilcoxon([r[4] for r in lo], [r[4] for r in hi]).pvalue)
        g = study.aggregates["groups"][topology]
        nm = [r[4] for r in rows if r[0] == topology]
        assert g["nmse"]["median"] == pytest.approx(np.median(nm))
        assert g["r_bar"]["mean"] == pytest.approx(np.mean([r[5] for r in rows if r[0] == topology]))
        assert g["r_bar"]["sd"] == pytest.approx(np.std([r[5] for r in rows if r[0] == topology], ddof=1))
        for p0 in (1.0, 2.0, 3.0):
            v = study.aggregates["regime"]["p0"][topology][f"{p0:g}"]
            assert v["nmse"]["median"] == pytest.approx(
                np.median([r[4] for r in rows if r[0] == topology and r[2] == p0])
            )
    sp = st.spearmanr([r[5] for r in rows], [r[4] for r in rows])
    assert t["spearman_rbar_nmse"]["statistic"] == pytest.approx(sp.statistic, abs=1e-12)
    assert t["spearman_rbar_nmse"]["p"] == pytest.approx(sp.pvalue, rel=1e-9)
    assert t["spearman_pr_nmse"]["p"] == pytest.approx(
        st.spearmanr([r[6] for r in rows], [r[4] for r in rows]).pvalue, rel=1e-9
    )
    assert t["median_nmse_reduction"] == pytest.approx(1 - np.median(sealed) / np.median(coupled))
    assert study.aggregates["ablation"]["best"]["2"] == ["P1", "P2"]  # the first pair, all pairs tie
    table = table2(study)
    assert f"{np.median(coupled):.3f}" in table and f"{np.median(sealed):.3f}" in table


def test_a_trial_without_ground_truth_is_listed_and_kept_for_diversity(tmp_path: Path) -> None:
    write(tmp_path, "a", seed=1)
    write(tmp_path, "b", seed=2, truth=False)
    code, stdout, stderr = run(["study", str(tmp_path), "--no-figures"])
    assert code == 0, stderr
    assert "no ground truth, so no NMSE (kept for MC and diversity): " in stdout and str(tmp_path / "b") in stdout
    assert "sealed (n=2, 1 with θ)" in stdout
    study = run_study([tmp_path])
    b = next(r for r in study.trials if r.name.endswith("/b"))
    assert b.nmse is None and b.sensitivity is None and all(s.nmse is None for s in b.subsets)
    assert np.isfinite(b.r_bar) and np.isfinite(b.ccc) and b.mc is not None
    sealed = study.aggregates["groups"]["sealed"]
    assert sealed["r_bar"]["n"] == 2 and sealed["nmse"]["n"] == 1


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("incomplete", "is incomplete: it stopped early: interrupted (Ctrl-C); its last row is at t = "),
        ("rate", "mixed sampling rates"),
        ("map", "mixed sensor maps"),
        ("short", "lasts 20.2 s: too short for the study"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path: Path, case: str, message: str) -> None:
    trials = tmp_path / "trials"
    trials.mkdir()
    write(trials, "good", seed=3)
    if case == "incomplete":
        p = write(trials, "half", seed=4)
        meta = json.loads(p.with_suffix(".json").read_text())
        meta.update(complete=False, stop_reason="interrupted (Ctrl-C)")
        p.with_suffix(".json").write_text(json.dumps(meta))
    elif case == "rate":
        write(trials, "fifty", seed=4, tick_hz=50)
    elif case == "map":
        write(trials, "swapped", seed=4, wiring=[WIRING[1], WIRING[0], *WIRING[2:]])
    else:
        write(trials, "short", 20.21, seed=4)
    out = tmp_path / "report"
    out.mkdir()
    (out / "report.md").write_text("an earlier report\n")
    code, stdout, stderr = run(["study", str(trials), "--out", str(out), "--overwrite"])
    assert code == 2 and stdout == ""
    assert stderr.startswith("host study: error: ") and stderr.count("\n") == 1 and message in stderr, stderr
    assert sorted(p.name for p in out.iterdir()) == ["report.md"]
    assert (out / "report.md").read_text() == "an earlier report\n"


def test_json_output_parses(campaign: Path) -> None:
    code, stdout, _ = run(["study", str(campaign / "coupled_axial_5"), str(campaign / "sealed_axial_5"), "--json"])
    assert code == 0
    doc = json.loads(stdout)
    assert doc["aggregates"]["topology"]["wilcoxon_nmse"]["pairs"] == 1
    assert doc["paper"]["table2"]["nmse"]["sealed"]["value"] == 0.148
    assert read_trial(campaign / "coupled_axial_5").meta["complete"]
