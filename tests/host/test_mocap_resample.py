"""pneumarc.mocap.resample: mocap at the telemetry's tick times, never across a gap.

Expected values are worked out here: linear interpolation by hand, angles of rotations about
one axis (which nlerp and slerp both interpolate through the same midpoint), and the lab's
own description of its logs (Motive at about 50 Hz under a 100 Hz logger).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from pneumarc.errors import PneumaError
from pneumarc.mocap.frames import MocapSeries
from pneumarc.mocap.resample import bracket, collapse_repeats, interpolate, nlerp, resample

LAB = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "lab"


def about_z(degrees: float) -> list[float]:
    half = math.radians(degrees) / 2
    return [0.0, 0.0, math.sin(half), math.cos(half)]


def test_linear_between_two_samples() -> None:
    out, ok = interpolate([0.0, 0.02], [[1.0, 10.0], [3.0, 30.0]], [True, True], [0.0, 0.005, 0.01, 0.02])
    assert ok.tolist() == [True, True, True, True]
    np.testing.assert_allclose(out, [[1.0, 10.0], [1.5, 15.0], [2.0, 20.0], [3.0, 30.0]])


def test_outside_the_samples_is_invalid() -> None:
    out, ok = interpolate([1.0, 1.02], [5.0, 6.0], [True, True], [0.99, 1.03])
    assert ok.tolist() == [False, False] and np.isnan(out).all()


@pytest.mark.parametrize(("gap", "bridged"), [(0.1, True), (0.12, False), (0.05, True)])
def test_a_gap_is_bridged_only_up_to_max_gap(gap: float, bridged: bool) -> None:
    out, ok = interpolate([0.0, gap], [0.0, 1.0], [True, True], [gap / 2], max_gap_s=0.1)
    assert ok.tolist() == [bridged]
    assert (out[0] == pytest.approx(0.5)) if bridged else np.isnan(out[0])


def test_untracked_frames_are_gaps() -> None:
    t = np.arange(30) * 0.01  # 100 Hz
    values = t * 100.0
    valid = np.ones(30, bool)
    valid[5] = False  # one lost frame: 20 ms between valid samples, bridged
    valid[12:24] = False  # 12 lost frames: 130 ms, not bridged
    target = t + 0.004
    out, ok = interpolate(t, values, valid, target, max_gap_s=0.1)
    assert ok[4] and ok[5] and out[5] == pytest.approx(target[5] * 100.0)
    assert not ok[11:24].any() and np.isnan(out[11:24]).all()
    assert ok[24:29].all() and not ok[29], "after the last sample"
    on_sample, ok_on = interpolate(t, values, valid, [0.11, 0.24], max_gap_s=0.1)
    assert ok_on.all() and on_sample.tolist() == pytest.approx([11.0, 24.0]), "on a valid sample beside the gap"


def test_the_bracket_indices_point_into_all_samples() -> None:
    i, j, w, ok = bracket([0.0, 0.01, 0.02, 0.03], [True, False, True, True], [0.005, 0.025])
    assert i.tolist() == [0, 2] and j.tolist() == [2, 3] and ok.all()
    np.testing.assert_allclose(w, [0.25, 0.5])


def test_times_must_increase() -> None:
    with pytest.raises(PneumaError, match=r"times must increase, but sample 2 \(0.010000 s\) follows 0.020000 s"):
        interpolate([0.0, 0.02, 0.01], [0, 1, 2], [True] * 3, [0.005])
    with pytest.raises(PneumaError, match="max_gap_s must be a positive"):
        interpolate([0.0, 0.02], [0, 1], [True] * 2, [0.005], max_gap_s=0.0)


def test_nlerp_takes_the_short_way_and_stays_unit() -> None:
    q = np.array([about_z(0), [-c for c in about_z(20)]])  # the second one with its sign flipped
    out, ok = nlerp([0.0, 0.02], q, [True, True], [0.01, 0.005])
    assert ok.all()
    np.testing.assert_allclose(out[0], about_z(10), atol=1e-12)  # the midpoint is slerp's
    assert np.linalg.norm(out[1]) == pytest.approx(1.0)
    assert 2 * math.degrees(math.atan2(out[1][2], out[1][3])) == pytest.approx(5.0, abs=0.01)


def series(t: np.ndarray, tip_deg: np.ndarray, tracked_tip: np.ndarray | None = None) -> MocapSeries:
    """RB 1 fixed at the identity, RB 2 fixed, RB 3 turned ``tip_deg`` about z and moving in x."""
    n = len(t)
    quat = np.zeros((n, 3, 4))
    quat[:, :2, 3] = 1.0
    quat[:, 2] = [about_z(a) for a in tip_deg]
    pos = np.zeros((n, 3, 3))
    pos[:, 0] = (0.0, 0.676, 0.0)
    pos[:, 1] = (0.0, 0.576, 0.0)
    pos[:, 2, 0] = t * 0.5  # x = 0.5 m/s * t
    pos[:, 2, 1] = 0.25
    tracked = np.ones((n, 3), bool)
    if tracked_tip is not None:
        tracked[:, 2] = tracked_tip
    return MocapSeries(t, (1, 2, 3), ("RB 1", "RB 2", "RB 3"), pos, quat, tracked)


def test_fifty_hertz_mocap_onto_a_hundred_hertz_grid_with_a_dropout() -> None:
    t = 1000.0 + np.arange(50) * 0.02  # 50 Hz on the mocap clock
    tip_deg = 10.0 + 20.0 * (t - 1000.0)  # a steady bend of 20 degrees per second
    tracked = np.ones(50, bool)
    tracked[20:27] = False  # RB 3 occluded 0.40 .. 0.52 s: 160 ms between its valid frames
    grid = 1000.003 + np.arange(100) * 0.01  # telemetry ticks, already on the mocap clock
    r = resample(series(t, tip_deg, tracked), grid)
    gap = (grid > t[19]) & (grid < t[27])
    after = grid > t[-1]
    assert r.mocap_valid.dtype == np.uint8
    assert r.mocap_valid.tolist() == (~gap & ~after).astype(int).tolist()
    ok = r.mocap_valid == 1
    np.testing.assert_allclose(r.theta_deg[ok], 10.0 + 20.0 * (grid[ok] - 1000.0), atol=1e-9)
    assert np.isnan(r.theta_deg[~ok]).all()
    np.testing.assert_allclose(r.position_m[ok, 2, 0], 0.5 * grid[ok], atol=1e-9)
    assert np.isnan(r.position_m[gap, 2]).all() and np.isnan(r.orientation_xyzw[gap, 2]).all()
    assert r.body_valid[gap, 0].all() and r.body_valid[gap, 1].all(), "the fixed bodies were seen all along"
    np.testing.assert_allclose(r.position_m[~after, 0], np.tile([0.0, 0.676, 0.0], (int(np.sum(~after)), 1)))
    assert after.sum() == 2 and np.isnan(r.position_m[after]).all()


def test_the_angle_bodies_can_be_chosen_by_name() -> None:
    t = np.arange(10) * 0.02
    s = series(t, np.full(10, 30.0))
    assert resample(s, [0.05], reference="RB 2", tip="RB 3").theta_deg[0] == pytest.approx(30.0)
    assert resample(s, [0.05], reference=1, tip=2).theta_deg[0] == pytest.approx(0.0)
    with pytest.raises(PneumaError, match="no rigid body named 'tip'"):
        resample(s, [0.05], tip="tip")


def test_the_default_gap_is_a_tenth_of_a_second() -> None:
    t = np.array([0.0, 0.1, 0.25])
    r = resample(series(t, np.array([0.0, 10.0, 20.0])), [0.05, 0.2])
    assert r.mocap_valid.tolist() == [1, 0]


@pytest.mark.parametrize(
    ("rows", "keep"),
    [
        ([1, 1, 2, 2, 2, 3], [True, False, True, False, False, True]),
        ([1, 2, 1, 1], [True, True, True, False]),
        ([np.nan, np.nan, 1, 1], [True, False, True, False]),  # NaN repeats NaN
        ([5], [True]),
    ],
)
def test_collapse_keeps_the_first_of_each_run(rows: list[float], keep: list[bool]) -> None:
    t = np.arange(len(rows)) * 0.01
    assert collapse_repeats(t, np.array(rows)[:, None]).tolist() == keep


def test_collapse_compares_whole_rows() -> None:
    v = np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 2.0], [0.0, 2.0]])
    assert collapse_repeats([0.0, 0.01, 0.02, 0.03], v).tolist() == [True, False, True, False]


def test_a_long_run_is_one_frame_unless_a_hold_is_given() -> None:
    t = np.arange(12) * 0.01
    v = np.ones((12, 1))
    assert collapse_repeats(t, v).tolist() == [True] + [False] * 11, "a stalled stream"
    assert np.flatnonzero(collapse_repeats(t, v, max_hold_s=0.05)).tolist() == [0, 5, 10]


def lab_log(name: str) -> list[dict[str, str]]:
    path = LAB / name
    if not path.exists():
        pytest.skip(f"the lab logs are not here ({LAB} is part of the project's shared data, not of a clone)")
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_the_lab_logs_mocap_collapses_to_about_fifty_hertz() -> None:
    rows = lab_log("oct16_circular_1-sensing-column.csv")
    t = np.array([float(r["time"]) for r in rows])
    cols = [f"mocap_{b}_{c}" for b in (1, 2, 3) for c in ("x", "y", "z", "qx", "qy", "qz", "qw")]
    values = np.array([[float(r[c]) for c in cols] for r in rows])
    started = np.flatnonzero(np.any(values != 0.0, axis=1))[0]  # the first rows are zeros
    keep = collapse_repeats(t[started:], values[started:])
    dt = np.diff(t[started:][keep])
    assert 0.3 < keep.mean() < 0.7, "about every other row repeats the previous frame"
    assert 0.015 < np.median(dt) < 0.025, "Motive at about 50 Hz"


def test_collapse_a_series_then_resample_it() -> None:
    t = np.arange(8) * 0.01  # a 100 Hz log of 50 Hz mocap: every frame twice
    tip = np.repeat([0.0, 2.0, 4.0, 6.0], 2)
    logged = series(t, tip)
    logged.position_m[:, 2, 0] = np.repeat([0.0, 0.01, 0.02, 0.03], 2)
    rows = np.concatenate([logged.position_m.reshape(8, -1), logged.orientation_xyzw.reshape(8, -1)], axis=1)
    frames = logged.take(collapse_repeats(logged.time_s, rows))
    assert frames.time_s.tolist() == [0.0, 0.02, 0.04, 0.06] and frames.frame_number.tolist() == [0, 2, 4, 6]
    r = resample(frames, [0.01, 0.05])
    np.testing.assert_allclose(r.theta_deg, [1.0, 5.0], atol=1e-9)  # not the staircase of the log
    np.testing.assert_allclose(r.position_m[:, 2, 0], [0.005, 0.025], atol=1e-12)
