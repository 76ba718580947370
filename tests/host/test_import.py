"""``host import`` on small logs written here: the column mapping, bad input as one-line errors,
the start-up rows, repeated mocap rows and gaps, and theta from independent quaternion algebra.

The expected values are worked out by hand from the rows below (comments say how); the lab's
own logs are in test_import_lab.py.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from import_helpers import one_line_error, run_cli
from pneumarc.cli import main
from pneumarc.errors import PneumaError
from pneumarc.importer import import_log, load_mapping, parse_log, preset, preset_names
from pneumarc.importer.mapping import mapping_from_dict
from pneumarc.trial import read_trial

MAPPING = """\
name = "tiny"
description = "five pouches a1..a5, two commands, bodies 1 and 3"
time = "t"
pouches = ["a1", "a2", "a3", "a4", "a5"]
commands = ["c2", "c3", ""]
[mocap]
bodies = { 1 = "r1_", 3 = "r3_" }
reference = 1
tip = 3
[trial]
waveform_from_name = ["axial", "circular"]
"""
HEADER = [
    "t",
    "a1",
    "a2",
    "a3",
    "a4",
    "a5",
    "c2",
    "c3",
    "other",
    *(f"r{b}_{s}" for b in (1, 3) for s in ("x", "y", "z", "qx", "qy", "qz", "qw")),
]


def hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊗ b, quaternions x, y, z, w (written out here, not taken from pneumarc)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def axis_angle(axis: str, deg: float) -> np.ndarray:
    h = math.radians(deg) / 2
    q = np.zeros(4)
    q["xyz".index(axis)] = math.sin(h)
    q[3] = math.cos(h)
    return q


# The reference body is turned 40 degrees about Y; the tip is the reference turned a further
# ALPHA about X, so the rotation from reference to tip is ALPHA exactly, whatever Eq. 3's code.
Q1 = axis_angle("y", 40.0)


def tip(alpha_deg: float) -> np.ndarray:
    return hamilton(Q1, axis_angle("x", alpha_deg))


def pose(x: float, q: np.ndarray) -> list[float]:
    return [x, 0.5, 0.25, *q]


def zeros7() -> list[float]:
    return [0.0] * 7


def write_log(path: Path, rows: list[list[float | str]], header: list[str] = HEADER) -> Path:
    lines = [",".join(header)] + [",".join(c if isinstance(c, str) else repr(float(c)) for c in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def row(t: float, pouches: list[float], cmds: tuple[float, float], ref: list[float], tip7: list[float]) -> list:
    return [t, *pouches, *cmds, 7.0, *ref, *tip7]


LIVE = [1.0, 1.1, 1.2, 1.3, 1.4]


def startup_log(tmp_path: Path) -> Path:
    """Rows 0-2 are the rig starting (row 0 all zeros; a5 first non-zero on row 3), then the mocap
    frames F2, F3, F4 each appear on one row and repeat on the next (a 50 Hz stream under a
    100 Hz log): F1 is current on rows 1-2 only, before the start."""
    f1 = pose(0.05, tip(5.0))
    f2, f3, f4 = pose(0.10, tip(10.0)), pose(0.20, tip(20.0)), pose(0.30, tip(30.0))
    ref = pose(1.0, Q1)
    return write_log(
        tmp_path / "circular_tiny.csv",
        [
            row(0.00, [0, 0, 0, 0, 0], (0, 0), zeros7(), zeros7()),
            row(0.01, [0, 0, 0, 0, 0], (5, 6), ref, f1),
            row(0.02, [1.0, 1.1, 1.2, 1.3, 0], (5, 6), ref, f1),
            row(0.03, LIVE, (5, 6), ref, f2),  # the first row with all five pouches: the start
            row(0.04, LIVE, (5, 6), ref, f2),
            row(0.05, LIVE, (5, 6), ref, f3),
            row(0.06, LIVE, (5, 6), ref, f3),
            row(0.07, LIVE, (5, 6), ref, f4),
            row(0.08, LIVE, (5, 6), ref, f4),  # after the last frame: nothing to interpolate towards
        ],
    )


@pytest.fixture
def mapping_file(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(MAPPING)
    return p


# --- the mapping --------------------------------------------------------------------------------


def test_presets_are_shipped_and_name_the_lab_layouts() -> None:
    assert preset_names() == ["oct16-raw", "oct25-cleaned"]
    raw = preset("oct16-raw")
    assert raw.pouches == ("pm_4_1", "pm_4_2", "pm_4_3", "pm_4_4", "pm_7_1")
    assert raw.commands == ("pd_3", "pd_7", "pd_8")
    assert (raw.reference_body, raw.tip_body, tuple(raw.bodies)) == (1, 3, (1, 2, 3))
    assert raw.bodies[2] == (
        "mocap_2_x",
        "mocap_2_y",
        "mocap_2_z",
        "mocap_2_qx",
        "mocap_2_qy",
        "mocap_2_qz",
        "mocap_2_qw",
    )
    cleaned = preset("oct25-cleaned")
    assert cleaned.pouches == tuple(f"Measured_pressure_Segment_1_pouch_{i}" for i in range(1, 6))
    assert cleaned.commands == tuple(f"Desired_pressure_segment_{s}" for s in (2, 3, 4))
    assert (cleaned.reference_body, cleaned.tip_body, tuple(cleaned.bodies)) == ("world", 3, (3,))


def test_mapping_file_parses_and_round_trips(mapping_file: Path) -> None:
    m = load_mapping(mapping_file)
    assert m.name == "tiny" and m.time == "t"
    assert m.commands == ("c2", "c3", None)
    assert m.bodies[3] == ("r3_x", "r3_y", "r3_z", "r3_qx", "r3_qy", "r3_qz", "r3_qw")
    assert m.defaults.waveform_in_name("Circular_run.csv") == "circular"
    again = mapping_from_dict(m.to_dict(), origin=m.origin)
    assert again == m


def test_body_columns_may_be_listed_one_by_one(tmp_path: Path) -> None:
    cols = ["px", "py", "pz", "ox", "oy", "oz", "ow"]
    text = MAPPING.replace('bodies = { 1 = "r1_", 3 = "r3_" }', f'bodies = {{ 1 = "r1_", 3 = {json.dumps(cols)} }}')
    p = tmp_path / "m.toml"
    p.write_text(text)
    assert load_mapping(p).bodies[3] == tuple(cols)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("pouches = [", "pouchez = ["), "unknown key 'pouchez'"),
        (('"a4", "a5"]', '"a4"]'), "expected 5 column names (P1..P5), got 4 entries"),
        (('"c2", "c3", ""', '"c2", "a1", ""'), "column 'a1' is mapped twice (P1 and segment 3 command)"),
        (("reference = 1", "reference = 2"), "reference body 2 is not one of the mapped bodies [1, 3]"),
        (("reference = 1", 'reference = "top"'), "expected a rigid body id or \"world\", got 'top'"),
        (("tip = 3", "tip = 1"), "the reference and the tip are the same body (1)"),
        (('waveform_from_name = ["axial", "circular"]', 'topology = "shared"'), "expected one of sealed, coupled"),
        (('name = "tiny"', 'name = "Tiny Layout"'), "expected one lower-case word"),
        (('time = "t"', "time = ["), "not valid TOML"),
    ],
)
def test_bad_mapping_files_name_the_problem(tmp_path: Path, change: tuple[str, str], message: str) -> None:
    p = tmp_path / "bad.toml"
    assert change[0] in MAPPING
    p.write_text(MAPPING.replace(*change))
    with pytest.raises(PneumaError) as e:
        load_mapping(p)
    assert message in str(e.value) and str(p) in str(e.value)


def test_unknown_preset_lists_the_valid_ones() -> None:
    with pytest.raises(PneumaError, match="unknown preset 'oct17': choose one of oct16-raw, oct25-cleaned"):
        preset("oct17")


# --- start-up rows and repeated mocap ---------------------------------------------------------


def test_startup_rows_are_dropped_and_repeats_collapse(tmp_path: Path, mapping_file: Path) -> None:
    src = startup_log(tmp_path)
    out = import_log(src, tmp_path / "trial", mapping_file)
    trial = read_trial(out)
    ticks, meta = trial.ticks, trial.meta
    # rows 3..8 are kept: t_s from row 3's time, seq = the source row index
    assert len(trial) == 6
    np.testing.assert_allclose(ticks["t_s"], [0.0, 0.01, 0.02, 0.03, 0.04, 0.05], atol=1e-9)
    np.testing.assert_array_equal(ticks["device_time_us"], [30000, 40000, 50000, 60000, 70000, 80000])
    np.testing.assert_array_equal(ticks["seq"], [3, 4, 5, 6, 7, 8])
    np.testing.assert_allclose(trial.pressures_psi(), np.tile(LIVE, (6, 1)))
    np.testing.assert_allclose(ticks["p_cmd_2_psi"], 5.0)
    np.testing.assert_allclose(ticks["p_cmd_3_psi"], 6.0)
    assert np.isnan(ticks["p_cmd_4_psi"]).all()  # not mapped: empty cells
    for empty in ("count_1", "dac_code_2", "theta_hat_deg", "host_rx_s", "status"):
        assert np.isnan(ticks[empty]).all(), empty
    # frames F2, F3, F4 at 0.03, 0.05, 0.07 s; a row between two frames is interpolated, not held:
    # row 4 (0.04 s) is halfway from F2 (x 0.10, theta 10) to F3 (x 0.20, theta 20)
    np.testing.assert_allclose(ticks["rb3_x"][:5], [0.10, 0.15, 0.20, 0.25, 0.30], atol=1e-9)
    np.testing.assert_allclose(ticks["theta_deg"][:5], [10.0, 15.0, 20.0, 25.0, 30.0], atol=1e-4)
    np.testing.assert_array_equal(ticks["mocap_valid"], [1, 1, 1, 1, 1, 0])  # row 8: after the last frame
    assert np.isnan(ticks["theta_deg"][5]) and np.isnan(ticks["rb3_x"][5])
    np.testing.assert_allclose(ticks["mocap_time_s"], [0.03, 0.04, 0.05, 0.06, 0.07, 0.08])
    np.testing.assert_allclose(trial.mocap["timestamp_s"], [0.03, 0.05, 0.07])
    np.testing.assert_allclose(trial.mocap["rb3_x"], [0.10, 0.20, 0.30])
    np.testing.assert_array_equal(trial.mocap["rb3_tracked"], [1, 1, 1])
    np.testing.assert_array_equal(trial.mocap["frame"], [2, 3, 4])  # frames 0 (zeros) and 1 (F1) are before it
    c = meta["counts"]
    assert (c["source_rows"], c["start_rows_dropped"], c["rows"], c["mocap_rows"]) == (9, 3, 6, 3)
    assert (c["mocap_repeated_rows"], c["ticks_without_mocap"], c["pouch_zero_cells"]) == (3, 1, 0)
    assert c["pouch_updates"] == 1  # the pouches hold LIVE from the first kept row on
    assert meta["trial"]["waveform"] == "circular" and meta["source"]["trial_fields_from"] == {"waveform": "file name"}
    assert meta["complete"] is True


def test_a_mocap_gap_is_not_bridged_beyond_max_gap(tmp_path: Path, mapping_file: Path) -> None:
    """The tip is untracked (all zeros) from 0.02 to 0.14 s: its tracked frames at 0.01 and 0.15 s
    are 0.14 s apart, more than the default 0.1 s, so the rows between them have no theta; with
    --max-gap 0.2 they are interpolated (theta 10 -> 24 over 0.14 s: 1 degree per 10 ms)."""
    ref = pose(1.0, Q1)
    rows = [row(0.00, LIVE, (1, 1), ref, pose(0.1, tip(9.0)))]
    rows.append(row(0.01, LIVE, (1, 1), ref, pose(0.1, tip(10.0))))
    rows += [row(0.01 * k, LIVE, (1, 1), ref, zeros7()) for k in range(2, 15)]
    rows += [row(0.15, LIVE, (1, 1), ref, pose(0.1, tip(24.0))), row(0.16, LIVE, (1, 1), ref, pose(0.1, tip(25.0)))]
    src = write_log(tmp_path / "gap.csv", rows)
    strict = parse_log(src, load_mapping(mapping_file))
    valid = strict.ticks["mocap_valid"]
    np.testing.assert_array_equal(valid, [1, 1] + [0] * 13 + [1, 1])
    assert strict.counts["mocap_untracked_frames"] == {"1": 0, "3": 1}  # the 13 zero rows are one frame
    assert strict.counts["ticks_without_mocap"] == 13
    loose = parse_log(src, load_mapping(mapping_file), max_gap_s=0.2)
    np.testing.assert_array_equal(loose.ticks["mocap_valid"], 1)
    np.testing.assert_allclose(loose.ticks["theta_deg"], [9, 10, *range(11, 24), 24, 25], atol=1e-4)
    out = import_log(src, tmp_path / "gap_trial", mapping_file)
    mocap = read_trial(out).mocap
    np.testing.assert_array_equal(mocap["rb3_tracked"], [1, 1, 0, 1, 1])  # the gap is a frame, untracked
    assert np.isnan(mocap["rb3_x"][2]) and mocap["rb1_tracked"][2] == 1


def test_world_reference_measures_from_motives_frame(tmp_path: Path, mapping_file: Path) -> None:
    """With reference "world" the tip's own rotation counts: tip(alpha) = Ry(40) Rx(alpha), whose
    angle is acos((tr R - 1) / 2), computed here from the rotation matrix."""
    log = parse_log(startup_log(tmp_path), load_mapping(mapping_file).with_bodies(reference="world"))

    def angle(q: np.ndarray) -> float:  # the rotation angle from the trace of q's rotation matrix
        x, y, z, _ = q
        trace = (1 - 2 * (y * y + z * z)) + (1 - 2 * (x * x + z * z)) + (1 - 2 * (x * x + y * y))
        return math.degrees(math.acos((trace - 1) / 2))

    expected = [angle(tip(a)) for a in (10.0, 20.0, 30.0)]
    assert expected[0] > 40.0  # the reference's 40 degrees now count
    np.testing.assert_allclose(log.ticks["theta_deg"][[0, 2, 4]], expected, atol=1e-6)


@pytest.mark.parametrize("change", [{"tip_body": None}, {"reference_body": None}, {"reference_body": 2}])
def test_a_mapping_made_in_python_without_its_tip_or_reference_is_one_error(
    tmp_path: Path, mapping_file: Path, change: dict[str, int | None]
) -> None:
    """load_mapping refuses these; a LogMapping built in Python with bodies but no tip, no
    reference, or one that is not mapped gets a PneumaError naming both, not a ValueError."""
    mapping = dataclasses.replace(load_mapping(mapping_file), **change)
    with pytest.raises(PneumaError, match=r"the tip \(.*\) and the reference \(.*\) must be mapped bodies \[1, 3\]"):
        parse_log(startup_log(tmp_path), mapping)


# --- bad input, through the command line ---------------------------------------------------------


def test_missing_column_names_the_column_and_the_file(tmp_path: Path, mapping_file: Path, capsys) -> None:
    header = [h if h != "a3" else "a_3" for h in HEADER]
    src = write_log(tmp_path / "log.csv", [row(0.0, LIVE, (1, 1), zeros7(), zeros7())], header)
    rc, _, err = run_cli(capsys, src, "--mapping", mapping_file, "--out", tmp_path / "x")
    err = one_line_error(rc, err)
    assert f"{src}: no column 'a3' (P3 in mapping tiny)" in err and "--mapping FILE.toml" in err
    assert not (tmp_path / "x.csv").exists()


def test_a_log_of_another_layout_gets_its_preset_suggested(tmp_path: Path, capsys) -> None:
    m = preset("oct25-cleaned")
    src = write_log(tmp_path / "cleaned.csv", [[0.0] * len(m.roles())], list(m.roles()))
    rc, _, err = run_cli(capsys, src, "--preset", "oct16-raw", "--out", tmp_path / "x")
    err = one_line_error(rc, err)
    assert "no column 'pm_4_1' (P1 in mapping oct16-raw)" in err and "use --preset oct25-cleaned" in err


def test_non_numeric_cell_names_line_and_column(tmp_path: Path, mapping_file: Path, capsys) -> None:
    rows = [row(0.01 * k, LIVE, (1, 1), zeros7(), zeros7()) for k in range(6)]
    rows[3][2] = "1.1x"  # data row 3 is line 5 of the file (the header is line 1); column a2
    src = write_log(tmp_path / "log.csv", rows)
    rc, _, err = run_cli(capsys, src, "--mapping", mapping_file, "--out", tmp_path / "x")
    err = one_line_error(rc, err)
    assert f"{src}: line 5, column 'a2': '1.1x' is not a number" in err


def test_unmapped_columns_are_not_read(tmp_path: Path, mapping_file: Path) -> None:
    rows = [row(0.01 * k, LIVE, (1, 1), zeros7(), zeros7()) for k in range(3)]
    rows[1][8] = "n/a"  # the column "other" is not in the mapping
    assert len(parse_log(write_log(tmp_path / "log.csv", rows), load_mapping(mapping_file))) == 3


def test_existing_output_is_refused_unless_overwrite(tmp_path: Path, mapping_file: Path, capsys) -> None:
    src = startup_log(tmp_path)
    out = tmp_path / "trial"
    assert run_cli(capsys, src, "--mapping", mapping_file, "--out", out)[0] == 0
    before = (tmp_path / "trial.csv").read_bytes()
    rc, _, err = run_cli(capsys, src, "--mapping", mapping_file, "--out", f"{out}.csv")
    err = one_line_error(rc, err)
    assert f"{out}.csv exists: choose another --out, or pass --overwrite to replace it" in err
    assert (tmp_path / "trial.csv").read_bytes() == before
    rc, stdout, _ = run_cli(capsys, src, "--mapping", mapping_file, "--out", out, "--overwrite", "--p0", "2")
    assert rc == 0 and "6 rows" in stdout and "3 start-up rows dropped" in stdout
    assert read_trial(out).meta["trial"]["p0_psi"] == 2.0


def test_the_log_itself_is_never_the_output(tmp_path: Path, mapping_file: Path, capsys) -> None:
    src = startup_log(tmp_path)
    before = src.read_bytes()
    rc, _, err = run_cli(capsys, src, "--mapping", mapping_file, "--out", src, "--overwrite")
    assert "would overwrite the log being imported" in one_line_error(rc, err)
    assert src.read_bytes() == before


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--preset", "oct99", "--out", "x"], "unknown preset 'oct99': choose one of oct16-raw, oct25-cleaned"),
        ([], "give the trial to write: --out PATH"),  # no preset or mapping: inferred (test_import_infer.py)
        (["--preset", "oct16-raw"], "give the trial to write: --out PATH"),
        (["--mapping", "missing.toml", "--out", "x"], "mapping file missing.toml not found"),
        (["--preset", "oct16-raw", "--out", "x", "--p0", "40"], "--p0: expected psi in 0..30, got 40"),
        (
            ["--preset", "oct16-raw", "--out", "x", "--waveform", "Two Words"],
            "--waveform: expected one lower-case word",
        ),
        (["--preset", "oct16-raw", "--out", "x", "--reference-body", "5"], "reference body 5 is not one of the mapped"),
    ],
)
def test_bad_options_are_one_line(tmp_path: Path, capsys, monkeypatch, argv: list[str], message: str) -> None:
    monkeypatch.chdir(tmp_path)
    src = startup_log(tmp_path)
    rc, _, err = run_cli(capsys, src, *argv)
    assert message in one_line_error(rc, err)


def test_rig_never_running_and_time_going_back_are_errors(tmp_path: Path, mapping_file: Path) -> None:
    dead = write_log(
        tmp_path / "dead.csv", [row(0.01 * k, [1, 1, 0, 1, 1], (1, 1), zeros7(), zeros7()) for k in range(4)]
    )
    with pytest.raises(PneumaError, match=r"column 'a3' \(P3\) is 0 or empty in every row"):
        parse_log(dead, load_mapping(mapping_file))
    back = write_log(tmp_path / "back.csv", [row(t, LIVE, (1, 1), zeros7(), zeros7()) for t in (0.0, 0.01, 0.01)])
    with pytest.raises(PneumaError, match=r"data row 2: t 0.01 s is not after the previous row's 0.01 s"):
        parse_log(back, load_mapping(mapping_file))


def test_a_torn_last_line_is_dropped_but_a_short_row_inside_is_an_error(tmp_path: Path, mapping_file: Path) -> None:
    src = startup_log(tmp_path)
    text = src.read_text()
    src.write_text(text + "0.09,1.0,1.1\n")  # the logger died mid-line
    log = parse_log(src, load_mapping(mapping_file))
    assert (len(log), log.counts["torn_rows_dropped"], log.counts["source_rows"]) == (6, 1, 9)
    lines = text.splitlines()
    lines.insert(4, "0.025,1.0")
    src.write_text("\n".join(lines) + "\n")
    with pytest.raises(PneumaError, match="line 5 has 2 fields, the header 23"):
        parse_log(src, load_mapping(mapping_file))


def test_metadata_says_where_the_trial_comes_from(tmp_path: Path, mapping_file: Path) -> None:
    src = startup_log(tmp_path)
    out = import_log(src, tmp_path / "t.json", mapping_file, topology="sealed", waveform="axial", pmax_psi=10)
    meta = read_trial(out).meta
    s = meta["source"]
    assert s["kind"] == "import" and s["file"] == src.name
    assert s["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert s["preset"] is None and s["mapping_file"] == str(mapping_file)
    assert s["mapping"] == load_mapping(mapping_file).to_dict()
    assert "PC clock" in s["clock"] and "non-zero" in s["start_rule"]
    assert meta["trial"] | {"duration_s": None} == {
        "topology": "sealed",
        "p0_psi": None,
        "waveform": "axial",
        "pmax_psi": 10,
        "period_s": None,
        "duration_s": None,
        "start_time_utc": None,
    }
    assert s["trial_fields_from"] == {"topology": "declared", "waveform": "declared", "pmax_psi": "declared"}
    assert meta["calibration"]["source"].startswith("as logged (psi)")
    assert (meta["mocap"]["reference_body"], meta["mocap"]["tip_body"], meta["mocap"]["bodies"]) == (1, 3, [1, 3])
    assert meta["firmware"] is None


def test_print_preset_gives_a_mapping_that_loads(tmp_path: Path, capsys) -> None:
    rc, out, _ = run_cli(capsys, "--print-preset", "oct25-cleaned")
    assert rc == 0 and "Jeevan-HM/Thesis clean_data.py" in out
    p = tmp_path / "copy.toml"
    p.write_text(out)
    assert load_mapping(p).to_dict() == preset("oct25-cleaned").to_dict()


def test_help_lists_presets_and_options(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["import", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for word in (
        "--preset",
        "--mapping",
        "--overwrite",
        "--max-gap",
        "{sealed,coupled}",
        "--p0",
        "--waveform",
        "oct16-raw",
        "oct25-cleaned",
    ):
        assert word in text
