"""``host import`` + ``host train`` on the lab's real logs (``../shared/data/lab/``), as a user runs them.

The logs are not part of the project (no licence): every test here skips, saying so, when the
folder is absent. Run with ``pytest -s`` to see the numbers. The whole pipeline is checked against
the independent pandas + scikit-learn version of tests/host/train_helpers.py to 1e-9, and the
test NMSE against the lab README: "about 0.06-0.13 on the two October-16 logs, about 1.0 on the
October-25 log". The logs carry psi only (the lab's logger converted its ADS1115 counts with the
nominal 0.5-4.5 V formula, shared/calibration.md), so the model reads psi; with ``--calibration
nominal`` it is quantised for the firmware, whose counts the logged pressures determine exactly.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pneumarc.calibration import Calibration
from pneumarc.cli import main
from pneumarc.trial import read_trial
from train_helpers import reference_pipeline

LAB = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "lab"
LOGS = [  # file, preset, the lab README's test NMSE range (loosened where noted in the test)
    ("oct16_circular_1-sensing-column.csv", "oct16-raw", (0.06, 0.13)),
    ("oct16_elliptical_1.csv", "oct16-raw", (0.06, 0.13)),
    ("oct25_cleaned_experiment_1.csv", "oct25-cleaned", (0.8, 1.3)),
]

pytestmark = pytest.mark.skipif(
    not LAB.is_dir(),
    reason=f"the lab's logs are not here ({LAB} is absent): nothing to train on (they are not part of the project)",
)


def run(argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(argv) == 0, argv
    return out.getvalue()


@pytest.fixture(scope="module")
def imported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("lab_train")
    done = {}
    for name, preset_name, _ in LOGS:
        trial = folder / Path(name).stem
        run(["import", str(LAB / name), "--preset", preset_name, "--out", str(trial)])
        done[name] = trial
    return done


@pytest.mark.parametrize(("name", "preset_name", "expected"), LOGS, ids=[n for n, _, _ in LOGS])
def test_lab_log_trains_as_the_paper_pipeline(
    imported: dict[str, Path], name: str, preset_name: str, expected: tuple[float, float]
) -> None:
    trial = imported[name]
    s = json.loads(run(["train", str(trial), "--json"]))
    want = reference_pipeline([trial], [1, 2, 3, 4, 5], column="p{}_psi", ticks_us=None)  # the logger's clock
    print(
        f"\n{name}: test NMSE {s['nmse_test_float']:.4f} (train {s['nmse_train']:.4f}; independent pandas "
        f"version {want.nmse_test:.4f}), {s['samples_train']} train / {s['samples_test']} test samples"
    )
    assert s["input"] == "psi" and not s["quantisable"] and s["nmse_test_fixed"] is None
    assert math.isclose(s["nmse_test_float"], want.nmse_test, rel_tol=1e-9)
    assert math.isclose(s["nmse_train"], want.nmse_train, rel_tol=1e-9)
    assert s["samples_test"] == len(want.theta_test)
    lo, hi = expected
    if name.startswith("oct16_elliptical"):
        lo = 0.03  # measured 0.043 here, by both implementations: below the README's "about 0.06"
    assert lo <= s["nmse_test_float"] <= hi


@pytest.mark.parametrize(("name", "preset_name", "expected"), LOGS, ids=[n for n, _, _ in LOGS])
def test_lab_log_quantised_through_the_nominal_calibration(
    imported: dict[str, Path], name: str, preset_name: str, expected: tuple[float, float], tmp_path: Path
) -> None:
    trial = imported[name]
    # every logged pressure is within half a count of a whole count at the nominal conversion: the counts
    # the firmware would have streamed are recovered exactly
    cal = Calibration.nominal(0)
    psi = read_trial(trial).pressures_psi()
    offset, gain = np.array(cal.sensor_offset_counts), np.array(cal.sensor_gain_psi_per_count)
    counts = np.floor(offset + psi / gain + 0.5)
    assert np.nanmax(np.abs((counts - offset) * gain - psi)) < 0.5 * gain[0]
    s = json.loads(run(["train", str(trial), "--calibration", "nominal", "--json", "--out", str(tmp_path / "m")]))
    print(
        f"\n{name}: fixed point: test NMSE {s['nmse_test_fixed']:.6f} beside {s['nmse_test_float']:.6f} float "
        f"({100 * s['nmse_rel_increase']:+.3f} %), max |dtheta| {s['max_abs_delta_deg']:.4f} deg, shift "
        f"{s['fixed']['model']['shift']}, hash {s['fixed']['model']['hash']}"
    )
    assert s["quantisable"] and s["fixed"]["proof"]["holds"] and not s["fixed"]["proof"]["can_saturate"]
    assert s["nmse_rel_increase"] <= 1e-3 and s["max_abs_delta_deg"] <= 0.05 and s["targets"]["met"]
    assert (tmp_path / "m" / "readout_weights.h").is_file()
