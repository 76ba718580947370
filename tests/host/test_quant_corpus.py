"""The quantisation corpus: the fixed-point readout within 0.05 deg and +0.1 % test NMSE of the float one.

The corpus (issue 11, §2): the default header's fixture (``shared/fixtures/``), the synthetic worst
cases of ``tests/host/data/quant_corpus/`` (``tools/make_quant_corpus.py``), and every lab log of
``../shared/data/lab/`` with ground truth, imported through a preset or a mapping written here
(``sep29_test_4_11.csv`` has none: every mocap cell is 0). The targets are the issue's; the fixed
readout is evaluated with the plain-integer reference ``tools/simavr/readout_ref.py`` and the float
one with pandas + scikit-learn (``train_helpers.reference_pipeline``), not with the pipeline's
own code. ``pytest -s`` prints the table: both schemes, every case.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pneumarc.calibration import Calibration
from pneumarc.cli import main
from pneumarc.train import train
from pneumarc.train.pipeline import TrainedReadout
from train_helpers import REPO, reference_pipeline

sys.path.insert(0, str(REPO / "tools" / "simavr"))
import readout_ref as ref  # noqa: E402

CORPUS = REPO / "tests" / "host" / "data" / "quant_corpus"
SYNTHETIC = sorted(p.with_suffix("").name for p in CORPUS.glob("*.json"))
FIXTURE = REPO / "shared" / "fixtures" / "vrig_sealed_p2_circular"
LAB = REPO.parent / "shared" / "data" / "lab"
MAX_DELTA_DEG, MAX_REL_NMSE = 0.05, 1e-3  # issue 11, §2
TABLE: list[str] = []

OCT23 = """name = "oct23-raw"
description = "The lab's raw logger with ARDUINO_IDS = [3, 6, 7, 8]: Segment 1 on Arduino 3 ch 1-4 + Arduino 7 ch 1"
time = "time"
pouches = ["pm_3_1", "pm_3_2", "pm_3_3", "pm_3_4", "pm_7_1"]
commands = ["pd_6", "pd_7", "pd_8"]
sensing_command = "pd_3"
[mocap]
bodies = { 1 = "mocap_1_", 2 = "mocap_2_", 3 = "mocap_3_" }
"""
# numbered columns: pm_1..pm_16 are four Arduinos' four channels in turn; pm_1..pm_4 do not move, pm_5..pm_8
# and pm_9 move together (the lab README), as Arduino 4 ch 1-4 + Arduino 7 ch 1 do in the October-16 logs
OCT09 = """name = "oct09-numbered"
description = "The lab's numbered layout of 2025-10-09: pm_5..pm_9 the sensing column, mocap_1..21 three bodies"
time = "time"
pouches = ["pm_5", "pm_6", "pm_7", "pm_8", "pm_9"]
commands = ["", "pd_7", "pd_8"]
sensing_command = "pd_4"
[mocap.bodies]
1 = ["mocap_1", "mocap_2", "mocap_3", "mocap_4", "mocap_5", "mocap_6", "mocap_7"]
2 = ["mocap_8", "mocap_9", "mocap_10", "mocap_11", "mocap_12", "mocap_13", "mocap_14"]
3 = ["mocap_15", "mocap_16", "mocap_17", "mocap_18", "mocap_19", "mocap_20", "mocap_21"]
"""
LOGS = [  # file, preset or mapping text, margin (s): oct09 lasts 14.6 s, shorter than the paper's 2 x 10 s margins
    ("oct16_circular_1-sensing-column.csv", "oct16-raw", 10.0),
    ("oct16_elliptical_1.csv", "oct16-raw", 10.0),
    ("oct25_cleaned_experiment_1.csv", "oct25-cleaned", 10.0),
    ("oct23_experiment_1.csv", OCT23, 10.0),
    ("oct09_experiment_2.csv", OCT09, 2.0),
]


def fixed_theta_deg(r: TrainedReadout, windows: np.ndarray) -> np.ndarray:
    """θ̂ of the integer model on count windows (n, m, L), in Python integers (readout_ref)."""
    q = r.fixed
    w = [list(row) for row in q.weights]
    return (
        np.array(
            [
                ref.finish(
                    ref.dot(w, [[ref.centre(int(v), q.centres[i]) for v in row] for i, row in enumerate(window)]),
                    q.bias,
                    q.shift,
                )[0]
                for window in windows
            ]
        )
        / 1000
    )


def eq8(y: np.ndarray, hat: np.ndarray) -> float:
    return float(np.sum((y - hat) ** 2) / np.sum((y - y.mean()) ** 2))


def row(name: str, r: TrainedReadout) -> str:
    m = r.metrics
    verdict = "met" if m["targets"]["met"] else "MISSED"
    rounding = m.get("input_rounding_max_deg")
    log = f"  (the log's psi rounding alone: {rounding:.4f} deg)" if rounding is not None else ""
    return (
        f"{name:36s} {r.quantised.scheme:15s} shift {r.fixed.shift:2d}  max |dθ| {m['max_abs_delta_deg']:.4f} deg  "
        f"NMSE {100 * m['nmse_rel_increase']:+8.4f} %  {verdict}{log}"
    )


@pytest.fixture(scope="module", autouse=True)
def _print_table():
    yield
    if TABLE:
        print("\nquantisation corpus (fixed vs float on the test samples):\n" + "\n".join(TABLE))


def test_the_corpus_is_what_its_script_writes() -> None:
    done = subprocess.run(
        [sys.executable, str(REPO / "tools" / "make_quant_corpus.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert len(SYNTHETIC) == 9


@pytest.mark.parametrize("name", [*SYNTHETIC, "vrig_sealed_p2_circular"])
def test_synthetic_and_fixture_cases_meet_the_targets(name: str) -> None:
    path = FIXTURE if name == "vrig_sealed_p2_circular" else CORPUS / name
    psi = name.startswith("psi_")  # pressures only, as an imported log: quantised through the nominal calibration
    cal = "nominal" if psi else None
    old, new = train([path], calibration=cal, scheme="nearest"), train([path], calibration=cal)
    TABLE.extend([row(name, old), row(name, new)])
    want = reference_pipeline([path], [1, 2, 3, 4, 5], column="p{}_psi" if psi else "count_{}")
    if psi:  # the counts the firmware would read (shared/calibration.md §2), and the float model on them
        nominal = Calibration.nominal(0)
        offset, gain = nominal.sensor_offset_counts[0], nominal.sensor_gain_psi_per_count[0]
        counts = np.floor(offset + want.windows_test / gain + 0.5)
        float_hat = new.float_model.predict(((counts - offset) * gain).transpose(0, 2, 1).reshape(len(counts), -1))
        nmse_float = eq8(want.theta_test, float_hat)
    else:  # the independent float model on the counts themselves
        counts, float_hat, nmse_float = want.windows_test, want.theta_hat_test, want.nmse_test
    theta = fixed_theta_deg(new, counts)
    delta = float(np.max(np.abs(theta - float_hat)))
    rel = eq8(want.theta_test, theta) / nmse_float - 1
    assert delta == pytest.approx(new.metrics["max_abs_delta_deg"], abs=1e-6)
    assert rel == pytest.approx(new.metrics["nmse_rel_increase"], abs=1e-6)
    assert delta <= MAX_DELTA_DEG and rel <= MAX_REL_NMSE
    proof = new.quantised.proof
    assert proof.holds and not proof.can_saturate and new.quantised.weights_saturated == 0


def test_the_old_scheme_misses_on_the_synthetic_corpus() -> None:
    # the corpus is hard: rounding each weight on its own (format v1's scheme until now) misses on most of it
    missed = [
        n
        for n in SYNTHETIC
        if not train([CORPUS / n], calibration="nominal" if n.startswith("psi_") else None, scheme="nearest").metrics[
            "targets"
        ]["met"]
    ]
    assert len(missed) >= 4, missed


@pytest.fixture(scope="module")
def lab_trials(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    if not LAB.is_dir():
        pytest.skip(f"the lab's logs are not here ({LAB} is absent): they are not part of the project")
    folder = tmp_path_factory.mktemp("quant_lab")
    out = {}
    for name, layout, _ in LOGS:
        trial = folder / Path(name).stem
        how = ["--preset", layout]
        if "\n" in layout:
            (folder / f"{trial.name}.toml").write_text(layout, encoding="utf-8")
            how = ["--mapping", str(folder / f"{trial.name}.toml")]
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(["import", str(LAB / name), *how, "--out", str(trial)]) == 0
        out[name] = trial
    return out


@pytest.mark.parametrize(("name", "layout", "margin"), LOGS, ids=[n for n, _, _ in LOGS])
def test_lab_logs_meet_the_targets(lab_trials: dict[str, Path], name: str, layout: str, margin: float) -> None:
    trial = lab_trials[name]
    old = train([trial], calibration="nominal", margin_s=margin, scheme="nearest")
    new = train([trial], calibration="nominal", margin_s=margin)
    TABLE.extend([row(Path(name).stem, old), row(Path(name).stem, new)])
    m = new.metrics
    assert m["max_abs_delta_deg"] <= MAX_DELTA_DEG and m["nmse_rel_increase"] <= MAX_REL_NMSE and m["targets"]["met"]
    assert new.quantised.proof.holds and not new.quantised.proof.can_saturate
    # the logs' psi (3-4 decimals) are not exactly the psi of whole counts: that rounding is reported apart
    # (a maximum of absolute values: what is checked is that there is some)
    assert m["input_rounding_max_deg"] is not None and m["input_rounding_max_deg"] > 0
