"""``host train`` end to end on the virtual rig: trained on the twin, built into the firmware, run.

1. A trial of the paper's circular waveform (10 psi, T = 10 s, sealed, P0 = 2 psi) on the native
   board; every telemetry frame becomes a trial-file row with the firmware's counts and the
   twin's bending angle (the paper's Eq. 3 from the tip's orientation, the top body level) of the
   plant step the counts were sampled in. ``pneumarc.train.train`` fits the paper's model on it
   and scores the float and fixed-point models on its test split.
2. The generated header is compiled into a native board of its own (``make -C sim native`` with
   the header's folder searched first: the checked-in header is never touched), which then runs
   a second trial (the same waveform on a twin of another seed). Its info frame must report the
   header's hash, and every θ̂ it streams must be ``pneumarc.train.emulate`` of the counts it
   streamed, frame by frame from the reset, warming and saturation flags included.

The NMSE of the float and on-chip estimates against the twin's θ on the second trial (from 10 s
on, as the paper discards the start) and their largest difference are printed (``pytest -s``).
Skips, saying why, when the native board cannot be built here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pneumarc import wire
from pneumarc.calibration import Calibration
from pneumarc.sim.plant import bending_angle_deg, to_motive
from pneumarc.train import emulate, generate_header, nmse, train
from pneumarc.trial import TrialWriter, read_trial
from sim_helpers import build_native_board, circular_trial, run_trial

REPO = Path(__file__).resolve().parents[2]
TICK_US = 10_000
READOUT_WARMING = int(wire.FLAGS["status"].readout_warming)
READOUT_SATURATED = int(wire.FLAGS["status"].readout_saturated)


def twin_theta(trial) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(counts (T, 5), θ of the twin (T,), seq (T,)) for every telemetry frame of a sim_helpers trial."""
    tel = trial.telemetry
    assert trial.link.seq_gaps == 0 and trial.link.error_count == 0
    plant = trial.plant_at()
    phase = tel[0].time_us % TICK_US
    theta = []
    for f in tel:
        rec = plant[f.time_us - phase]  # the step this tick's conversions ran in
        _, tip = to_motive(rec.tip_pos, rec.tip_quat)
        theta.append(bending_angle_deg((0.0, 0.0, 0.0, 1.0), tip))  # rigid body 1, the fixed top, is level
    return (np.array([f.fields["adc_counts"] for f in tel]), np.array(theta), np.array([f.seq for f in tel]))


def write_rig_trial(path: Path, trial) -> Path:
    counts, theta, seq = twin_theta(trial)
    t_us = np.array([f.time_us for f in trial.telemetry])
    psi = Calibration.nominal(0).counts_to_psi(counts)
    w = TrialWriter(
        path,
        {
            "source": {"kind": "virtual rig (tests/host/test_train_rig.py)"},
            "firmware": {"tick_hz": trial.info.fields["tick_hz"]},
            "calibration": Calibration.nominal(0).to_dict(),
        },
        flush_every_s=1e9,
    )
    for j in range(len(t_us)):
        w.write_tick(
            {
                "t_s": (t_us[j] - t_us[0]) / 1e6,
                "device_time_us": t_us[j],
                "seq": seq[j],
                **{f"count_{i + 1}": counts[j, i] for i in range(5)},
                **{f"p{i + 1}_psi": psi[j, i] for i in range(5)},
                "theta_deg": theta[j],
                "mocap_valid": 1,
            }
        )
    w.close(True, "done")
    return path


@pytest.fixture(scope="module")
def trained(native: list[str], tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("rig_train")
    first = run_trial(native, "native", circular_trial(0.5, 60.5), topology="sealed", p0_psi=2.0, seed=5, limit_s=240.0)
    path = write_rig_trial(folder / "rig_circular", first)
    readout = train([path])
    return folder, path, readout


@pytest.fixture(scope="module")
def board(trained) -> list[str]:
    folder, _, readout = trained
    include = folder / "include"
    include.mkdir()
    (include / "readout_weights.h").write_text(generate_header(readout))
    out = folder / "build"
    build_native_board(include, out)
    return [str(out / "libboard_native.so")]


def test_training_on_the_virtual_rig(trained) -> None:
    _, path, r = trained
    m = r.metrics
    rows = len(read_trial(path))
    print(
        f"\nvirtual rig, circular, sealed, P0 = 2 psi, {rows} ticks: test NMSE {m['nmse_test_float']:.5f} float, "
        f"{m['nmse_test_fixed']:.5f} fixed point ({100 * m['nmse_rel_increase']:+.4f} %), max |dtheta| "
        f"{m['max_abs_delta_deg']:.5f} deg, shift {r.fixed.shift}, hash 0x{r.fixed.hash:08X}"
    )
    assert rows >= 6000 and r.float_model.input == "counts"
    info = m["per_trial"][0]
    # seq skips the numbers of the stats and ack frames between telemetry frames: no tick is missing
    assert info["frame_gaps"] == 0 and info["window_broken"] == 0 and info["no_target"] == 0
    assert m["samples_train"] + m["samples_test"] == info["kept_rows"] - (r.fixed.lags - 1)
    assert m["nmse_test_float"] < 0.5, "the twin's angle is linearly decodable from its pouches"
    assert m["nmse_rel_increase"] <= 1e-3 and m["max_abs_delta_deg"] <= 0.05 and m["targets"]["met"]
    assert r.quantised.proof.holds and not r.quantised.proof.can_saturate


def test_the_firmware_streams_the_emulated_theta_frame_by_frame(trained, board: list[str]) -> None:
    _, _, r = trained
    second = run_trial(board, "native", circular_trial(0.5, 25.5), topology="sealed", p0_psi=2.0, seed=6, limit_s=240.0)
    info = second.info.fields
    assert info["weights_hash"] == r.fixed.hash, "the board runs the generated header"
    assert second.frames[0].fields["code"] == wire.EventCode.boot and second.frames[0].fields["arg"] == 0
    assert info["readout_lags"] == 20 and info["readout_sensor_mask"] == 0b11111
    tel = second.telemetry
    assert np.all(np.diff([f.time_us for f in tel]) == TICK_US), "one frame per tick since the reset"
    counts, theta, _ = twin_theta(second)
    streamed = np.array([f.fields["theta_mdeg"] for f in tel])
    status = np.array([f.fields["status"] for f in tel])
    want = emulate(r.fixed, counts)
    bad = np.flatnonzero(streamed != want.theta_mdeg)
    assert bad.size == 0, (
        f"{bad.size} of {len(tel)} frames differ, the first at tick {bad[0] + 1}: "
        f"{streamed[bad[0]]} mdeg, emulated {want.theta_mdeg[bad[0]]}"
    )
    assert np.array_equal((status & READOUT_WARMING) != 0, want.warming)
    assert np.array_equal((status & READOUT_SATURATED) != 0, want.saturated) and not want.saturated.any()
    assert len(np.unique(streamed)) > 500, "θ̂ moved: the comparison is not of a constant"

    # the on-chip estimate against the twin and against the float model, from 10 s on
    lags = r.fixed.lags
    clamped = np.clip(counts, 0, 32767).astype(float)[:, list(r.float_model.sensors)]
    features = np.hstack([clamped[lags - 1 - k : len(clamped) - k] for k in range(lags)])  # lag-major, Eq. 6
    float_hat = r.float_model.predict(features)  # for ticks lags-1 ... on
    start = 1000  # tick 1000 = 10 s after the reset
    chip, truth, float_hat = streamed[start:] / 1000.0, theta[start:], float_hat[start - (lags - 1) :]
    delta = float(np.max(np.abs(chip - float_hat)))
    print(
        f"\nsecond trial (twin seed 6), {len(chip)} ticks from 10 s on: NMSE vs the twin "
        f"{nmse(truth, float_hat):.5f} float, {nmse(truth, chip):.5f} on-chip; max |on-chip - float| {delta:.5f} deg"
    )
    assert delta <= 0.05
