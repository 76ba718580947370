"""The fast ablation (pneumarc.study.ablation: one Gram matrix per trial, subsets as sub-blocks)
against the straightforward loop written here: pandas reads the trial file, each subset gets its
own StandardScaler + Ridge(0.01) (tests/host/train_helpers.reference_pipeline for NMSE; the
MC loop below, one fit per delay and input, scored with sklearn's r2_score). They must agree to
1e-9 on every one of the 31 subsets. The benchmark (``host study --bench``) runs small here and
prints its times; nothing asserts on time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from sklearn.linear_model import Ridge
from sklearn.metrics import r2_score
from sklearn.preprocessing import StandardScaler

from pneumarc.study.ablation import all_subsets, best_subsets, feature_columns, reference_scores, subset_scores
from pneumarc.study.bench import bench
from pneumarc.study.per_trial import analyse_trial, trial_problems
from pneumarc.study.regression import GramStats, SubsetScore
from pneumarc.train import train
from pneumarc.train.synthetic import synthetic_trial, write_trial
from pneumarc.trial import read_trial
from train_helpers import reference_pipeline

DELAYS = 40


def circular_commands(t_s: np.ndarray, pmax: float) -> dict[str, np.ndarray]:
    """The paper's Eq. 4, three phases 120 degrees apart, f = 0.1 Hz."""
    return {
        f"p_cmd_{seg}_psi": pmax / 2 * (1 + np.sin(2 * np.pi * 0.1 * t_s + ph))
        for seg, ph in ((2, 0.0), (3, 2 * np.pi / 3), (4, 4 * np.pi / 3))
    }


@pytest.fixture(scope="module")
def trial_files(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("ablation")
    out = []
    for i, (p0, pmax) in enumerate(((1.0, 10.0), (3.0, 5.0))):
        t = synthetic_trial(folder / f"syn{i}", 80.0, i, p0_psi=p0, pmax_psi=pmax, arm=i)
        t.ticks.update(circular_commands(t.ticks["t_s"], pmax))
        t.ticks["mocap_valid"][1500:1530] = 0  # a gap in the ground truth: those rows are no sample
        t.meta["trial"] = {"waveform": "circular", "topology": "sealed", "p0_psi": p0, "pmax_psi": pmax}
        write_trial(folder / f"syn{i}", t)
        out.append(folder / f"syn{i}")
    return out


def reference_mc(path: Path, pouches: tuple[int, ...], delays: int = DELAYS) -> float:
    df = pd.read_csv(f"{path}.csv")
    t = df["t_s"] - df["t_s"].iloc[0]
    df = df[(t >= 10) & (t <= t.iloc[-1] - 10)].reset_index(drop=True)
    state = df[[f"count_{p}" for p in pouches]].clip(0, 32767)
    u = df[["p_cmd_2_psi", "p_cmd_3_psi", "p_cmd_4_psi"]]
    ok = u.shift(delays).notna().all(axis=1)  # the samples whose K earlier rows are inside the margins
    n_train = int(ok.sum()) * 7 // 10
    x = state[ok].to_numpy()
    mean_r2 = []
    for k in range(1, delays + 1):
        y = u.shift(k)[ok].to_numpy()
        r2 = []
        for j in range(3):
            scaler = StandardScaler().fit(x[:n_train])
            ridge = Ridge(alpha=0.01).fit(scaler.transform(x[:n_train]), y[:n_train, j])
            r2.append(r2_score(y[n_train:, j], ridge.predict(scaler.transform(x[n_train:]))))
        mean_r2.append(np.mean(r2))
    return float(sum(max(0.0, v) for v in mean_r2))


MC_SAMPLE = ((0,), (4,), (1, 4), (0, 2, 4), (0, 1, 2, 3, 4))  # the MC loop is 120 fits a subset: a sample


def test_every_subset_agrees_with_the_straightforward_loop(trial_files: list[Path]) -> None:
    for n, path in enumerate(trial_files):
        trial = read_trial(path)
        p = trial_problems(trial)
        fast = subset_scores(
            GramStats.of(p.theta.x, p.theta.y, p.theta.n_train),
            GramStats.of(p.memory.x, p.memory.y, p.memory.n_train),
            20,
            DELAYS,
            0.01,
        )
        assert [s.sensors for s in fast] == all_subsets() and len(fast) == 31
        worst_nmse = worst_mc = 0.0
        for score in fast:
            pouches = tuple(s + 1 for s in score.sensors)
            ref = reference_pipeline([path], pouches)
            worst_nmse = max(worst_nmse, abs(score.nmse - ref.nmse_test))
            if n == 0 and score.sensors in MC_SAMPLE:
                worst_mc = max(worst_mc, abs(score.mc - reference_mc(path, pouches)))
        print(
            f"\n{path.name}: largest |fast - loop| over 31 subsets: NMSE {worst_nmse:.1e}"
            + (f", MC over {len(MC_SAMPLE)} of them {worst_mc:.1e}" if n == 0 else "")
        )
        assert worst_nmse <= 1e-9 and worst_mc <= 1e-9


def test_the_full_set_is_host_train_s_number(trial_files: list[Path]) -> None:
    for path in trial_files:
        trial = read_trial(path)
        result = analyse_trial(trial)
        want = train([trial], quantise_model=False).metrics["nmse_test_float"]
        assert result.nmse == pytest.approx(want, rel=1e-12)
        assert result.score((0, 1, 2, 3, 4)).nmse == pytest.approx(want, abs=1e-9)
        for sensors in ((1, 4), (0, 2, 3)):
            sub = train([trial], sensors, quantise_model=False).metrics["nmse_test_float"]
            assert result.score(sensors).nmse == pytest.approx(sub, abs=1e-9)


def test_the_product_s_own_reference_loop_agrees_too(trial_files: list[Path]) -> None:
    p = trial_problems(read_trial(trial_files[0]))
    sets = [(0,), (1, 4), (0, 1, 2, 3, 4)]
    fast = subset_scores(
        GramStats.of(p.theta.x, p.theta.y, p.theta.n_train),
        GramStats.of(p.memory.x, p.memory.y, p.memory.n_train),
        20,
        DELAYS,
        0.01,
        sets,
    )
    slow = reference_scores(p.theta, p.memory, 20, DELAYS, 0.01, sets)
    for a, b in zip(fast, slow, strict=True):
        assert a.nmse == pytest.approx(b.nmse, abs=1e-9) and a.mc == pytest.approx(b.mc, abs=1e-9)


def test_feature_columns_are_lag_major() -> None:
    assert feature_columns((1, 4), 3).tolist() == [1, 4, 6, 9, 11, 14]


def test_best_subsets_take_the_lowest_median() -> None:
    def trial(scores: dict[tuple[int, ...], float]) -> list[SubsetScore]:
        return [SubsetScore(s, scores.get(s, 1.0), None) for s in all_subsets()]

    # (4,) is best alone in two of three trials; (1, 4) has the lowest median among pairs
    trials = [
        trial({(4,): 0.5, (0,): 0.9, (1, 4): 0.2, (1, 2, 4): 0.15}),
        trial({(4,): 0.6, (0,): 0.4, (1, 4): 0.3, (0, 1): 0.1}),
        trial({(4,): 0.55, (0,): 0.95, (1, 4): 0.25, (1, 2, 4): 0.2}),
    ]
    best = best_subsets(trials)
    assert best[1] == (4,) and best[2] == (1, 4) and best[3] == (1, 2, 4) and best[5] == (0, 1, 2, 3, 4)


def test_bench_prints_both_times_and_the_ratio() -> None:
    lines: list[str] = []
    r = bench(trials=2, seconds=60.0, repeat=1, log=lines.append)
    print("\n" + "\n".join(lines))
    assert any("ratio" in line for line in lines)
    assert r.max_abs_nmse_diff <= 1e-9 and r.max_abs_mc_diff <= 1e-9 and r.subsets == 31
