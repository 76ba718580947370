"""``host import LOG --out NAME`` with no preset or mapping, on synthetic logs in every layout the lab's
logger and cleaning scripts write (``import_helpers``: the wiring of each layout is the one the lab's
clean_data.py states, so the expected pouches come from the lab's code, not from the importer).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from import_helpers import (
    WIRING_478,
    WIRING_3678,
    Rig,
    cleaned_columns,
    one_line_error,
    raw_columns,
    run_cli,
    write_csv,
)
from pneumarc.importer import load_mapping
from pneumarc.trial import read_trial


def check_theta(trial, rig: Rig) -> None:
    """Theta is the angle the helper turned the tip by (interpolated between 50 Hz frames)."""
    valid = trial.ticks["mocap_valid"] == 1
    assert valid.mean() > 0.95
    t_src = trial.ticks["t_s"] + rig.t[rig.startup]
    truth = 8.0 + 4.0 * np.sin(2 * math.pi * 0.1 * t_src)
    if trial.meta["mocap"]["reference_body"] == "world":  # the tip is Ry(12 deg) Rx(theta): w = cos 6 cos(theta/2)
        truth = np.degrees(2 * np.arccos(math.cos(math.radians(6.0)) * np.cos(np.radians(truth) / 2)))
    # the frame on two rows dates from its first row: at most one row late, 0.25 deg/row at most here
    assert np.abs(trial.theta_deg()[valid] - truth[valid]).max() < 0.03


# layout name -> (columns, writer options, expected P1..P5, expected commands of segments 2, 3, 4, sensing)
LAYOUTS = {
    # main.py DataLogger (HDF5 era) columns written to CSV by experiments/h5_to_csv.py: step_id first
    "pd_A pm_A_C mocap_N_ [3,6,7,8]": (
        lambda rig: raw_columns(rig, [3, 6, 7, 8], WIRING_3678, step_id=True),
        {},
        ["pm_3_1", "pm_3_2", "pm_3_3", "pm_3_4", "pm_7_1"],
        ["pd_6", "pd_7", "pd_8"],
        "pd_3",
    ),
    # the October-16 order [4, 3, 7, 8], Arduino 3 unconnected: the column moves to Arduino 4
    "pd_A pm_A_C mocap_N_ [4,3,7,8]": (
        lambda rig: raw_columns(rig, [4, 3, 7, 8], {((4 if a == 3 else a), c): r for (a, c), r in WIRING_3678.items()}),
        {"bom": True},
        ["pm_4_1", "pm_4_2", "pm_4_3", "pm_4_4", "pm_7_1"],
        ["pd_3", "pd_7", "pd_8"],
        "pd_4",
    ),
    # main.py th_data_exchange_high (CSV era): mocapN_x, np.array2string cells
    "pd_A pm_A_C mocapN [4,7,8]": (
        lambda rig: raw_columns(rig, [4, 7, 8], WIRING_478, mocap="mocapN"),
        {"padded": True},
        ["pm_4_3", "pm_4_4", "pm_7_1", "pm_7_2", "pm_7_3"],
        ["pd_4", "pd_7", "pd_8"],
        None,
    ),
    "pd_A pm_N mocap_1..21": (
        lambda rig: raw_columns(rig, [4, 7, 8], WIRING_478, mocap="numbered", numbered=True),
        {},
        ["pm_3", "pm_4", "pm_5", "pm_6", "pm_7"],
        ["pd_4", "pd_7", "pd_8"],
        None,
    ),
    "no commands logged": (
        lambda rig: raw_columns(rig, [4, 7, 8], WIRING_478, mocap="numbered", numbered=True, commands=False),
        {},
        ["pm_3", "pm_4", "pm_5", "pm_6", "pm_7"],
        [None, None, None],
        None,
    ),
    "cleaned mocap_rigid_body_": (
        lambda rig: cleaned_columns(rig, "thesis"),
        {},
        [f"Measured_pressure_Segment_1_pouch_{k}" for k in range(1, 6)],
        [f"Desired_pressure_segment_{s}" for s in (2, 3, 4)],
        "Desired_pressure_segment_1",
    ),
    "cleaned Rigid_body_N_": (
        lambda rig: cleaned_columns(rig, "rigid"),
        {},
        [f"Measured_pressure_Segment_1_pouch_{k}" for k in range(1, 6)],
        [f"Desired_pressure_segment_{s}" for s in (2, 3, 4)],
        "Desired_pressure_segment_1",
    ),
    "cleaned segment_1_2": (
        lambda rig: cleaned_columns(rig, "sep"),
        {},
        [f"Measured_pressure_Segment_1_pouch_{k}" for k in range(1, 6)],
        ["Desired_pressure_segment_1_2", "Desired_pressure_segment_3", "Desired_pressure_segment_4"],
        None,
    ),
}


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_every_layout_imports_without_a_mapping(tmp_path, capsys, layout: str) -> None:
    make, options, pouches, commands, sensing = LAYOUTS[layout]
    rig = Rig()
    cols = make(rig)
    src = write_csv(tmp_path / "circular_log.csv", cols, **options)
    rc, out, err = run_cli(capsys, src, "--out", tmp_path / "t")
    assert rc == 0, err
    trial = read_trial(tmp_path / "t")
    s = trial.meta["source"]
    assert s["inferred"] is True and s["mapping"]["pouches"] == pouches
    assert s["mapping"]["commands"] == [c or "" for c in commands]
    assert s["mapping"].get("sensing_command") == sensing
    np.testing.assert_allclose(
        trial.pressures_psi(), np.column_stack([cols[c][rig.startup :] for c in pouches]), atol=1e-4
    )
    check_theta(trial, rig)
    assert trial.meta["trial"]["waveform"] == "circular"  # from the file name
    assert trial.meta["sanity"] == []  # 100 Hz, fresh readings every row, mocap valid, a clear choice
    # the evidence is printed: every pouch column with its verdict
    for i, c in enumerate(pouches, 1):
        assert f"chosen: P{i}" in next(line for line in out.splitlines() if line.strip().startswith(c + " "))


def test_the_saved_mapping_reads_back_to_the_same_import(tmp_path, capsys) -> None:
    rig = Rig()
    src = write_csv(tmp_path / "log.csv", raw_columns(rig, [4, 7, 8], WIRING_478, mocap="numbered", numbered=True))
    rc, _, err = run_cli(capsys, src, "--out", tmp_path / "new" / "a", "--save-mapping", tmp_path / "m.toml")
    assert rc == 0, err  # the trial's folder is made
    assert load_mapping(tmp_path / "m.toml").pouches == ("pm_3", "pm_4", "pm_5", "pm_6", "pm_7")
    rc, _, err = run_cli(capsys, src, "--out", tmp_path / "b", "--mapping", tmp_path / "m.toml")
    assert rc == 0, err
    assert (tmp_path / "new" / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert (tmp_path / "new" / "a.mocap.csv").read_bytes() == (tmp_path / "b.mocap.csv").read_bytes()
    # --save-mapping alone infers, prints the evidence and writes no trial
    rc, out, _ = run_cli(capsys, src, "--save-mapping", tmp_path / "only.toml")
    assert rc == 0 and "chosen P1..P5: pm_3, pm_4, pm_5, pm_6, pm_7" in out and not (tmp_path / "only.csv").exists()
    assert (tmp_path / "only.toml").read_text().split("\n", 1)[1] == (tmp_path / "m.toml").read_text().split("\n", 1)[1]


# --- data sanity ----------------------------------------------------------------------------------


def codes(trial) -> list[str]:
    return [f["code"] for f in trial.meta["sanity"]]


def test_a_slow_log_and_sample_and_hold_are_reported_with_the_effective_rate(tmp_path, capsys) -> None:
    """32 rows a second and readings held for 17 rows: rate 32 Hz; new values at 32/17 = 1.9 Hz;
    20 lags = 20/32 = 0.62 s holding 20/17 = 1.2 readings (arithmetic from the helper's settings)."""
    rig = Rig(rows=1700, rate_hz=32.0, hold=17)
    src = write_csv(tmp_path / "slow.csv", raw_columns(rig, [3, 6, 7, 8], WIRING_3678))
    rc, out, err = run_cli(capsys, src, "--out", tmp_path / "t")
    assert rc == 0, err
    trial = read_trial(tmp_path / "t")
    found = {f["code"]: f["message"] for f in trial.meta["sanity"]}
    assert set(found) == {"rate_off_nominal", "sample_and_hold"}
    assert "rows come at 32.0 Hz (median interval 31.25 ms), not the nominal 100 Hz" in found["rate_off_nominal"]
    assert "20 lags span 0.625 s" in found["rate_off_nominal"]
    assert (
        "repeat for 17.0 rows" in found["sample_and_hold"]
        and "new values at 1.9 Hz under 32.0 Hz rows" in found["sample_and_hold"]
        and "only 1.2 distinct readings" in found["sample_and_hold"]
    )
    assert "WARNING rate_off_nominal" in out and "WARNING sample_and_hold" in out


def test_a_dead_mapped_pouch_is_reported(tmp_path, capsys) -> None:
    rig = Rig()
    cols = raw_columns(rig, [3, 6, 7, 8], WIRING_3678)
    src = write_csv(tmp_path / "log.csv", cols)
    mapping = tmp_path / "m.toml"
    mapping.write_text(
        'name = "dead"\ntime = "time"\npouches = ["pm_3_1", "pm_3_2", "pm_6_2", "pm_3_4", "pm_7_1"]\n'
        '[mocap]\nbodies = { 1 = "mocap_1_", 3 = "mocap_3_" }\n'
    )
    rc, out, err = run_cli(capsys, src, "--out", tmp_path / "t", "--mapping", mapping)
    assert rc == 0, err
    (finding,) = read_trial(tmp_path / "t").meta["sanity"]
    assert finding["code"] == "dead_channel" and finding["message"].startswith("P3 (pm_6_2) is constant: std 0.00")
    assert "WARNING dead_channel: P3 (pm_6_2)" in out


def test_mocap_that_is_never_valid_is_refused_unless_no_mocap_ok(tmp_path, capsys) -> None:
    """A lab user imports to train and score: a trial without any theta can do neither, so the import
    stops (exit 2, nothing written) and says how to import the pressures anyway."""
    rig = Rig(mocap="zero")
    src = write_csv(tmp_path / "log.csv", raw_columns(rig, [3, 6, 7, 8], WIRING_3678))
    rc, _, err = run_cli(capsys, src, "--out", tmp_path / "t")
    err = one_line_error(rc, err)
    assert "mocap valid on 0.0 % of rows: no rigid body is ever tracked" in err and "--no-mocap-ok" in err
    assert not list(tmp_path.glob("t*"))
    rc, out, err = run_cli(capsys, src, "--out", tmp_path / "t", "--no-mocap-ok")
    assert rc == 0, err
    trial = read_trial(tmp_path / "t")
    assert codes(trial) == ["mocap_never_valid"] and np.isnan(trial.theta_deg()).all()
    assert "WARNING mocap_never_valid" in out


def test_a_log_without_mocap_columns_needs_no_mocap_ok_too(tmp_path, capsys) -> None:
    cols = {k: v for k, v in raw_columns(Rig(), [3, 6, 7, 8], WIRING_3678).items() if not k.startswith("mocap")}
    src = write_csv(tmp_path / "log.csv", cols)
    assert "the log has no mocap columns" in one_line_error(*run_cli(capsys, src, "--out", tmp_path / "t")[::2])
    assert run_cli(capsys, src, "--out", tmp_path / "t", "--no-mocap-ok")[0] == 0
    assert codes(read_trial(tmp_path / "t")) == ["mocap_never_valid"]


def test_mocap_valid_on_part_of_the_rows_is_reported(tmp_path, capsys) -> None:
    """The tip is lost 0.4 s of every second (more than --max-gap 0.1 s): about 60 % valid."""
    src = write_csv(tmp_path / "log.csv", raw_columns(Rig(mocap="gaps"), [3, 6, 7, 8], WIRING_3678))
    assert run_cli(capsys, src, "--out", tmp_path / "t")[0] == 0
    trial = read_trial(tmp_path / "t")
    (f,) = trial.meta["sanity"]
    assert f["code"] == "mocap_partly_valid" and 0.55 < trial.ticks["mocap_valid"].mean() < 0.65


# --- refusals: table-driven, one line, nothing written ------------------------------------------------


def six_alike(rig: Rig) -> dict[str, np.ndarray]:
    """Six channels of one column signal (a column plus one more pouch on it): which five is undecidable."""
    wiring = {(3, c): f"s{c}" for c in range(1, 5)} | {(7, 1): "s5", (7, 2): "s3"}
    return raw_columns(rig, [3, 6, 7, 8], wiring)


def four_only(rig: Rig) -> dict[str, np.ndarray]:
    """Four pouches move together, the rest are dead or move alone: no five to choose."""
    return raw_columns(rig, [3, 6, 7, 8], {(3, c): f"s{c}" for c in range(1, 5)} | {(7, 1): "loner", (8, 3): "c3"})


def field_mismatch(tmp_path):
    """time, 4 pd, 16 pm, 21 mocap: 42 fields; line 11 of the file gets one more."""
    src = write_csv(tmp_path / "log.csv", raw_columns(Rig(rows=50), [3, 6, 7, 8], WIRING_3678))
    lines = src.read_text().splitlines()
    assert len(lines[0].split(",")) == 42
    lines[10] += ",0.5"
    src.write_text("\n".join(lines) + "\n")
    return src


REFUSALS = [
    (
        "six channels alike",
        lambda p: write_csv(p / "log.csv", six_alike(Rig())),
        [
            "cannot tell which five channels are the sensing column: 6 channels move together equally; candidates: "
            "pm_3_1+pm_3_2+pm_3_3+pm_3_4+pm_7_1",
            "pm_3_2+pm_3_3+pm_3_4+pm_7_1+pm_7_2",
            "--mapping FILE.toml",
        ],
    ),
    (
        "four channels only",
        lambda p: write_csv(p / "log.csv", four_only(Rig())),
        ["no five live channels move together", "candidates: ", "--mapping FILE.toml"],
    ),
    ("header and rows differ", field_mismatch, ["line 11 has 43 fields, the header 42"]),
    (
        "no time column",
        lambda p: write_csv(p / "log.csv", {"t": np.arange(3.0), "pm_1": np.ones(3)}),
        ["no 'time' column"],
    ),
    (
        "no pressure columns",
        lambda p: write_csv(p / "log.csv", {"time": np.arange(3.0), "x": np.ones(3)}),
        ["no measured-pressure columns"],
    ),
]


@pytest.mark.parametrize(("case", "make", "messages"), REFUSALS, ids=[r[0] for r in REFUSALS])
def test_unclear_or_broken_logs_are_refused_in_one_line(tmp_path, capsys, case, make, messages) -> None:
    src = make(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    rc, _, err = run_cli(capsys, src, "--out", tmp_path / "t")
    err = one_line_error(rc, err)
    for m in messages:
        assert m in err, (m, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_the_sanity_contract_is_a_list_of_code_and_message(tmp_path, capsys) -> None:
    """meta["sanity"] = [{"code", "message"}, ...], as host train/study read it (trial_format.md)."""
    src = write_csv(tmp_path / "log.csv", raw_columns(Rig(rate_hz=98.0), [3, 6, 7, 8], WIRING_3678))
    assert run_cli(capsys, src, "--out", tmp_path / "t")[0] == 0
    sanity = json.loads((tmp_path / "t.json").read_text())["sanity"]
    assert sanity == [{"code": "rate_off_nominal", "message": sanity[0]["message"]}]
    assert "98.0 Hz" in sanity[0]["message"]


def test_save_mapping_never_replaces_a_file_unasked(tmp_path, capsys) -> None:
    src = write_csv(tmp_path / "log.csv", raw_columns(Rig(), [3, 6, 7, 8], WIRING_3678))
    keep = tmp_path / "m.toml"
    keep.write_text("# mine\n")
    rc, _, err = run_cli(capsys, src, "--save-mapping", keep)
    assert f"{keep} exists: choose another --save-mapping file, or pass --overwrite" in one_line_error(rc, err)
    assert keep.read_text() == "# mine\n"
    assert run_cli(capsys, src, "--save-mapping", keep, "--overwrite")[0] == 0
    assert load_mapping(keep).pouches == ("pm_3_1", "pm_3_2", "pm_3_3", "pm_3_4", "pm_7_1")
    # with --out too: refused before the trial is written
    rc, _, err = run_cli(capsys, src, "--out", tmp_path / "t", "--save-mapping", keep)
    assert "exists: choose another --save-mapping file" in one_line_error(rc, err)
    assert not list(tmp_path.glob("t.*"))
