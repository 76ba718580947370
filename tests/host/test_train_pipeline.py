"""``pneumarc.train.train`` against the paper's pipeline written out independently (pandas and
scikit-learn, from the CSV as pandas reads it: tests/host/train_helpers.py), on trial files
with lost mocap, a lost telemetry frame and negative counts; and the fixed-point model's scores
against a folding and an integer readout written here from shared/readout_format.md §1 and §4
(with tools/simavr/readout_ref.py's plain-integer arithmetic)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from pneumarc.errors import PneumaError
from pneumarc.train import train
from pneumarc.train.synthetic import synthetic_trial, write_trial
from train_helpers import REPO, reference_pipeline, write_synthetic

_spec = importlib.util.spec_from_file_location("readout_ref_train", REPO / "tools" / "simavr" / "readout_ref.py")
assert _spec is not None and _spec.loader is not None
ref = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ref)


def _damaged(path: Path, seconds: float, rng: int) -> Path:
    """A synthetic trial with 1.5 s of lost mocap, some rows flagged invalid, a lost frame and
    negative counts (which the firmware clamps to 0)."""
    t = synthetic_trial(path, seconds, rng)
    ticks = t.ticks
    ticks["theta_deg"][2500:2650] = np.nan  # mocap lost for 1.5 s
    ticks["mocap_valid"][2500:2650] = 0
    ticks["mocap_valid"][4000:4010] = 0  # flagged invalid, θ present
    ticks["count_2"][3000:3003] = [-3, -40, -1]
    keep = np.ones(len(t), dtype=bool)
    keep[3500] = False  # one telemetry frame lost on the link: device_time_us jumps by two ticks
    for k in ticks:
        ticks[k] = ticks[k][keep]
    write_trial(path, t)
    return path


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("pipeline")
    return [_damaged(folder / "a", 70.0, 21), write_synthetic(folder, "b", seconds=45.0, rng=22)]


@pytest.mark.parametrize(("sensors", "lags"), [((0, 1, 2, 3, 4), 20), ((1, 2, 4), 20), ((4,), 5), ((0, 3), 1)])
def test_the_pipeline_is_the_paper_pipeline(trials: list[Path], sensors: tuple[int, ...], lags: int) -> None:
    r = train(trials, sensors, lags)
    want = reference_pipeline(trials, [s + 1 for s in sensors], lags)
    m = r.metrics
    assert m["samples_train"] == want.samples_train and m["samples_test"] == len(want.theta_test)
    assert math.isclose(m["nmse_train"], want.nmse_train, rel_tol=1e-9, abs_tol=1e-12)
    assert math.isclose(m["nmse_test_float"], want.nmse_test, rel_tol=1e-9, abs_tol=1e-12)
    assert np.allclose(r.float_model.coef, want.coef, rtol=1e-9, atol=1e-9)
    assert math.isclose(r.float_model.intercept, want.intercept, rel_tol=1e-9)
    assert r.float_model.input == "counts"


def test_invalid_mocap_rows_are_dropped_but_serve_as_lags(trials: list[Path]) -> None:
    r = train(trials[:1], (0, 1, 2, 3, 4), 20)
    info = r.metrics["per_trial"][0]
    assert info["no_target"] == 150 + 10  # the 1.5 s of NaN θ and the 10 rows with mocap_valid = 0
    assert info["frame_gaps"] == 1 and info["window_broken"] == 19  # the 19 samples whose lags cross the gap
    assert info["clamped_counts"] == 3
    # 70 s at 100 Hz minus one lost frame; kept: t_rel in [10, t_end - 10]; samples: kept - (L - 1) - the above
    assert info["rows"] == 6999
    assert info["samples_train"] + info["samples_test"] == info["kept_rows"] - 19 - 160 - 19


def _fold(r, want) -> tuple[list[int], list[list[int]], int, int]:
    """Section 4 of shared/readout_format.md, from the fitted float model's numbers."""
    fm = r.float_model
    m, lags = fm.m, fm.lags
    mu = fm.mean.reshape(lags, m)
    sigma = fm.scale.reshape(lags, m)
    beta = fm.coef.reshape(lags, m)
    centres = [min(32767, max(0, math.floor(float(np.mean(mu[:, i])) + 0.5))) for i in range(m)]
    w_mdeg = [[1000 * beta[k, i] / sigma[k, i] for k in range(lags)] for i in range(m)]
    shift = max(s for s in range(31) if all(abs(math.floor(w * 2**s + 0.5)) <= 32767 for row in w_mdeg for w in row))
    b = fm.intercept + sum(beta[k, i] * (centres[i] - mu[k, i]) / sigma[k, i] for i in range(m) for k in range(lags))
    weights = [[math.floor(w * 2**shift + 0.5) for w in row] for row in w_mdeg]
    return centres, weights, math.floor(1000 * 2**shift * b + 0.5), shift


def test_the_fixed_point_scores_are_the_folded_integer_readout(trials: list[Path]) -> None:
    r = train(trials, (1, 2, 4), 20, scheme="nearest")  # §4's rounding of each value on its own
    want = reference_pipeline(trials, [2, 3, 5], 20)
    centres, weights, bias, shift = _fold(r, want)
    assert (list(r.fixed.centres), [list(w) for w in r.fixed.weights], r.fixed.bias, r.fixed.shift) == (
        centres,
        weights,
        bias,
        shift,
    )
    # the integer readout of §1 on every test window, in Python integers (readout_ref)
    theta = []
    for window in want.windows_test.astype(int):
        d = [[ref.centre(int(v), centres[i]) for v in row] for i, row in enumerate(window)]
        theta.append(ref.finish(ref.dot(weights, d), bias, shift)[0] / 1000)
    theta = np.array(theta)
    y = want.theta_test
    nmse_fixed = float(np.sum((y - theta) ** 2) / np.sum((y - y.mean()) ** 2))
    m = r.metrics
    assert math.isclose(m["nmse_test_fixed"], nmse_fixed, rel_tol=1e-9)
    assert math.isclose(m["max_abs_delta_deg"], float(np.max(np.abs(theta - want.theta_hat_test))), abs_tol=1e-9)
    # the targets: at most +0.1 % NMSE and 0.05 deg from the float model on the test set
    assert m["nmse_rel_increase"] <= 1e-3 and m["max_abs_delta_deg"] <= 0.05 and m["targets"]["met"]


def test_error_feedback_is_the_default_and_scored_by_the_integer_readout(trials: list[Path]) -> None:
    r = train(trials, (1, 2, 4), 20)
    want = reference_pipeline(trials, [2, 3, 5], 20)
    q = r.fixed
    assert r.quantised.scheme == "error-feedback"
    assert list(q.centres) == _fold(r, want)[0]  # the centres are §4's; the weights and bias are chosen jointly
    theta = np.array(
        [
            ref.finish(
                ref.dot(
                    [list(w) for w in q.weights],
                    [[ref.centre(int(v), q.centres[i]) for v in row] for i, row in enumerate(window)],
                ),
                q.bias,
                q.shift,
            )[0]
            / 1000
            for window in want.windows_test.astype(int)
        ]
    )
    m = r.metrics
    assert math.isclose(m["max_abs_delta_deg"], float(np.max(np.abs(theta - want.theta_hat_test))), abs_tol=1e-9)
    assert m["nmse_rel_increase"] <= 1e-3 and m["max_abs_delta_deg"] <= 0.05 and m["targets"]["met"]


def test_psi_is_used_when_the_counts_are_absent(tmp_path: Path) -> None:
    t = synthetic_trial(tmp_path / "lab_like", 60.0, 4)
    for i in range(1, 6):
        t.ticks[f"count_{i}"] = np.full(len(t), np.nan)  # what `host import` writes for a lab log
    write_trial(tmp_path / "lab_like", t)
    r = train([tmp_path / "lab_like"])
    want = reference_pipeline([tmp_path / "lab_like"], [1, 2, 3, 4, 5], column="p{}_psi")
    assert r.float_model.input == "psi" and r.fixed is None and "reads pressures (psi)" in r.fixed_unavailable
    assert math.isclose(r.metrics["nmse_test_float"], want.nmse_test, rel_tol=1e-9)
    assert r.metrics["nmse_test_fixed"] is None
    # with the nominal calibration (the synthetic psi are the nominal conversion of whole counts, so the
    # counts the firmware would read are recovered exactly): quantised, and within the targets
    r = train([tmp_path / "lab_like"], calibration="nominal")
    assert r.fixed is not None and r.metrics["targets"]["met"]
    with pytest.raises(PneumaError, match="counts"):
        train([tmp_path / "lab_like"], source="counts")
    # the trial's own calibration (a recorder writes it in the metadata): here the nominal one again
    assert train([tmp_path / "lab_like"], calibration="trial").fixed == r.fixed
    t.meta["calibration"] = {"source": "as logged (psi)"}  # what `host import` writes: no offsets, no gains
    write_trial(tmp_path / "lab_like", t, overwrite=True)
    with pytest.raises(PneumaError, match="no counts -> psi calibration"):
        train([tmp_path / "lab_like"], calibration="trial")


def test_randomness_is_injected() -> None:
    a = synthetic_trial("x", 30.0, np.random.default_rng(9)).ticks["theta_deg"]
    b = synthetic_trial("x", 30.0, 9).ticks["theta_deg"]
    c = synthetic_trial("x", 30.0, 10).ticks["theta_deg"]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
