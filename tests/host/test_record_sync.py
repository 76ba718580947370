"""Mocap on the tick grid, checked where the truth is known: the virtual rig.

On the rig (sim/README.md, "Time on the virtual rig"), a tick at device time d samples the plant
state of the step that starts at ``d // 10 ms * 10 ms`` of device time, which is simulated time
``that + t_boot``; the mocap frame of that state has exposure stamp ``simulated time + 1000 s``.
``t_boot`` is read from the rig's own step records (simulated minus device time). The recorder
knows none of this: it fits both streams' receive times (shared/sync.md). Every row's
``mocap_time_s`` must be within one tick of the truth, with and without an injected constant
mocap latency, and θ must be the twin's bending angle, computed here from the twin's tip
quaternion (rigid body 1 is fixed with identity orientation, so θ is the tip's rotation angle).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from record_helpers import host_record, running_rig

TICK_US = 10_000
MOCAP_OFFSET_S = 1000.0  # MocapOptions.clock_offset_s default


def truth_theta_deg(tip_quat_wxyz) -> float:
    return math.degrees(2 * math.acos(min(1.0, abs(tip_quat_wxyz[0]))))


@pytest.mark.parametrize("latency_ms", [0.0, 30.0])
def test_alignment_error_is_within_one_tick(native, tmp_path, latency_ms: float) -> None:
    out = tmp_path / "sync"
    with running_rig(speed=1.5, latency_ms=latency_ms) as run:
        proc = host_record(out, run.port, "--mocap", run.mocap, "--duration", "6")
        stdout, stderr = proc.communicate(timeout=120)
        steps = [r for _, r in run.steps()]
        resyncs = run.rig.stats.pace_resyncs
    assert proc.returncode == 0, stderr
    ticks = pd.read_csv(out.with_suffix(".csv"))
    meta = json.loads(out.with_suffix(".json").read_text())
    boots = {r.sim_us - r.device_us for r in steps[-100:]}
    assert len(boots) == 1
    boot_us = boots.pop()
    by_sim = {r.sim_us: r for r in steps}
    valid = ticks[ticks["mocap_valid"] == 1]
    assert len(valid) > 0.9 * len(ticks), meta["counts"]
    sample_us = valid["device_time_us"] // TICK_US * TICK_US
    truth_s = (sample_us + boot_us) / 1e6 + MOCAP_OFFSET_S
    err = (valid["mocap_time_s"] - truth_s).abs()
    print(
        f"latency {latency_ms} ms: alignment error median {err.median() * 1e3:.2f} ms, max {err.max() * 1e3:.2f} ms"
        f" over {len(valid)} ticks; sync {meta['sync']}"
    )
    if resyncs:
        # The machine could not keep the rig's pace: its relation to the wall clock stepped, and the
        # two fits restart at different moments (shared/sync.md: receive times need a steady pace).
        # Only the typical row is promised then.
        print(f"the rig fell behind its pace {resyncs} times: checking the median only")
        assert err.median() <= TICK_US / 1e6
    else:
        assert err.max() <= TICK_US / 1e6
    # θ: the state sampled by the tick is the step record that ended at the tick's sample time.
    want = np.array([truth_theta_deg(by_sim[int(s) + boot_us].tip_quat) for s in sample_us])
    dtheta = np.abs(valid["theta_deg"].to_numpy() - want)
    assert np.median(dtheta) < 0.05 and dtheta.max() < 1.0, (np.median(dtheta), dtheta.max())


def test_avr_trial_has_every_frame_theta_and_metadata(avr, tmp_path) -> None:
    out = tmp_path / "avr"
    with running_rig("avr", speed=1.0) as run:
        proc = host_record(out, run.port, "--mocap", run.mocap, "--duration", "5", "--topology", "sealed", "--p0", "1")
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    ticks = pd.read_csv(out.with_suffix(".csv"))
    meta = json.loads(out.with_suffix(".json").read_text())
    c = meta["counts"]
    assert meta["complete"] and meta["firmware"]["board"] == "megaatmega2560"
    assert c["rows"] == c["frames"] == len(ticks) and c["seq_gaps"] == 0 and c["overruns"] == 0
    assert (np.diff(ticks["device_time_us"]) == TICK_US).all()  # every frame, none lost
    assert ticks["mocap_valid"].mean() > 0.9
    assert ticks["theta_deg"].max() > 1.0  # the arm bends under the circular waveform
    assert ticks["theta_hat_deg"].notna().all()  # the chip's estimate on every row
    mocap = pd.read_csv(out.with_name("avr.mocap.csv"))
    assert c["mocap_frames"] == len(mocap) and len(mocap) >= 100 * 5
