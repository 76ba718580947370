"""``host import ARCHIVE.h5``: the lab logger's monthly HDF5 archives, written here as its main.py
writes them (``import_helpers.write_h5``), listed, imported one by one or all, and the bad cases."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from import_helpers import WIRING_3678, Rig, logger_attrs, raw_columns, run_cli, write_h5
from pneumarc.importer.h5_archive import list_experiments, read_experiment
from pneumarc.trial import read_trial

EXP_A = "exp_041_axial_Nov12_15h17m"
EXP_B = "exp_042_circular_Nov12_15h40m"


def logger_columns(rig: Rig, *, later: bool) -> dict[str, np.ndarray]:
    """DataLogger's columns; mocap NaN until the first message (main.py log(): math.nan)."""
    cols = raw_columns(
        rig, [3, 6, 7, 8], WIRING_3678, step_id=True, extra=("config_seg1_psi", "config_max_psi") if later else ()
    )
    for b in (1, 2, 3):
        for s in ("x", "y", "z", "qx", "qy", "qz", "qw"):
            cols[f"mocap_{b}_{s}"][:6] = np.nan
    return cols


@pytest.fixture
def archive(tmp_path):
    rig_a, rig_b = Rig(rows=900), Rig(rows=700, seed=2)
    path = write_h5(
        tmp_path / "2025_November.h5",
        {
            EXP_A: (logger_columns(rig_a, later=False), logger_attrs("axial", [3, 6, 7, 8], old=True)),
            EXP_B: (logger_columns(rig_b, later=True), logger_attrs("circular", [3, 6, 7, 8])),
        },
    )
    return path, rig_a, rig_b


def test_list_names_every_experiment(archive, capsys) -> None:
    path, _, _ = archive
    rc, out, _ = run_cli(capsys, path, "--list")
    assert rc == 0
    lines = out.splitlines()
    assert lines[0] == f"{path}: 2 experiments"
    # the helper wrote 900 and 700 rows; step_id, time, 4 pd, 16 pm, 21 mocap, mocap_time_rel_s (+2 config)
    assert lines[1].split() == [
        EXP_A,
        "rows",
        "900",
        "columns",
        "44",
        "waveform",
        "axial",
        "timestamp",
        "2025-11-12T15:17:03.123456",
    ]
    assert lines[2].split()[:7] == [EXP_B, "rows", "700", "columns", "46", "waveform", "circular"]


def test_one_experiment_imports_with_its_attributes(archive, tmp_path, capsys) -> None:
    path, rig, _ = archive
    rc, out, err = run_cli(capsys, path, "--exp", EXP_A, "--out", tmp_path / "trials")
    assert rc == 0, err
    trial = read_trial(tmp_path / "trials" / EXP_A)
    s = trial.meta["source"]
    assert s["file"] == "2025_November.h5" and s["archive"]["experiment"] == EXP_A
    assert s["archive"]["timestamp"] == "2025-11-12T15:17:03.123456"
    assert s["archive"]["arduino_ids"] == [3, 6, 7, 8] and s["archive"]["target_pressures_psi"] == [3.0] * 4
    assert trial.meta["trial"]["waveform"] == "axial"
    assert s["trial_fields_from"]["waveform"] == "archive attribute wave_function"
    assert s["mapping"]["pouches"] == ["pm_3_1", "pm_3_2", "pm_3_3", "pm_3_4", "pm_7_1"]
    # float32 storage: psi to about 1e-6 relative; the six NaN mocap rows are start-up, then theta is valid
    cols = logger_columns(Rig(rows=900), later=False)  # the same rig again (its noise is seeded)
    np.testing.assert_allclose(trial.pressures_psi()[:, 0], cols["pm_3_1"][rig.startup :].astype(np.float32), atol=1e-5)
    assert trial.ticks["mocap_valid"][10:-2].all()  # the last row is after the last frame
    assert trial.meta["sanity"] == []
    assert "chosen P1..P5: pm_3_1, pm_3_2, pm_3_3, pm_3_4, pm_7_1" in out


def test_all_experiments_import_into_the_folder(archive, tmp_path, capsys) -> None:
    path, _, _ = archive
    rc, _, err = run_cli(capsys, path, "--all", "--out", tmp_path / "nov")
    assert rc == 0, err
    assert sorted(p.name for p in (tmp_path / "nov").glob("*.json")) == [f"{EXP_A}.json", f"{EXP_B}.json"]
    assert read_trial(tmp_path / "nov" / EXP_B).meta["trial"]["waveform"] == "circular"


def test_bytes_attributes_and_float64_data_read_the_same(tmp_path) -> None:
    """h5py returns bytes for fixed-length string attributes: they are decoded."""
    rig = Rig(rows=300)
    path = write_h5(
        tmp_path / "a.h5",
        {EXP_A: (logger_columns(rig, later=False), logger_attrs("axial", [3, 6, 7, 8]))},
        dtype="float64",
        bytes_attrs=True,
    )
    table, attrs = read_experiment(path, EXP_A)
    assert table.header[:3] == ["step_id", "time", "pd_3"] and attrs["wave_function"] == "axial"
    assert list_experiments(path)[0]["waveform"] == "axial"


def broken(tmp_path, what: str):
    path = tmp_path / "2025_December.h5"
    if what == "csv":
        path = tmp_path / "log.csv"
        path.write_text("time,pm_1\n0,1\n")
        return path
    if what == "text":
        path.write_text("time,pm_1\n0,1\n")
        return path
    rig = Rig(rows=50)
    write_h5(path, {EXP_A: (logger_columns(rig, later=False), logger_attrs("axial", [3, 6, 7, 8]))})
    with h5py.File(path, "a") as f:
        g = f[EXP_A]
        if what == "no data":
            del g["data"]
        elif what == "no columns":
            del g.attrs["columns"]
        elif what == "short columns":
            g.attrs["columns"] = ["time", "pd_3"]
    return path


BAD = [
    ("not HDF5", "text", ["--list"], "not a readable HDF5 archive (file signature not found)"),
    (
        "missing experiment",
        "ok",
        ["--exp", "exp_999", "--out", "o"],
        f"no experiment 'exp_999' (it has: {EXP_A}); --list lists them",
    ),
    ("group without data", "no data", ["--exp", EXP_A, "--out", "o"], "no 'data' dataset in the experiment's group"),
    ("group without columns", "no columns", ["--all", "--out", "o"], "the group has no 'columns' attribute"),
    (
        "columns do not match",
        "short columns",
        ["--exp", EXP_A, "--out", "o"],
        "the 'columns' attribute names 2 columns, the data has 44",
    ),
    ("nothing chosen", "ok", ["--out", "o"], "say what to import, --exp NAME or --all"),
    ("no output folder", "ok", ["--all"], "give the folder of the trials: --out DIR"),
    (
        "one mapping for all",
        "ok",
        ["--all", "--out", "o", "--save-mapping", "m.toml"],
        "--save-mapping takes one experiment (--exp NAME), not --all",
    ),
    ("list on a CSV log", "csv", ["--list"], "--list, --exp and --all are for HDF5 archives (.h5)"),
]


@pytest.mark.parametrize(("case", "what", "argv", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_archives_are_one_line_errors(tmp_path, capsys, monkeypatch, case, what, argv, message) -> None:
    path = broken(tmp_path, "ok" if what == "ok" else what)
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    rc, _, err = run_cli(capsys, path, *argv)
    assert rc == 2 and err.startswith("host import: error: ") and err.count("\n") == 1, err
    assert message in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no folder, no trial


@pytest.mark.parametrize("damage", ["truncate 0.5", "truncate 0.95", "flip 0.3", "flip 0.6", "flip 0.9", "flip 0.98"])
def test_a_damaged_archive_is_a_one_line_error(tmp_path, capsys, damage: str) -> None:
    """Cut short, or 200 bytes inverted at a fraction of the file: h5py's errors become one line
    (a flip that lands in unused space may leave the archive readable: then it imports)."""
    how, frac = damage.split()
    path = tmp_path / "a.h5"
    write_h5(path, {EXP_A: (logger_columns(Rig(rows=3000), later=False), logger_attrs("axial", [3, 6, 7, 8]))})
    data = bytearray(path.read_bytes())
    at = int(len(data) * float(frac))
    if how == "truncate":
        data = data[:at]
    else:
        data[at : at + 200] = bytes(b ^ 0xFF for b in data[at : at + 200])
    path.write_bytes(bytes(data))
    for argv in (["--list"], ["--all", "--out", tmp_path / "o"]):
        rc, _, err = run_cli(capsys, path, *argv)
        assert rc in (0, 2), err
        if rc == 2:
            assert err.startswith("host import: error: ") and err.count("\n") == 1, err
        elif how == "truncate":
            pytest.fail(f"a truncated archive was accepted: {argv}")


def test_all_is_refused_whole_when_one_experiment_has_no_mocap(tmp_path, capsys) -> None:
    """mocap_enabled false: the logger wrote no mocap columns (main.py); --all checks every experiment
    before writing any, so nothing is half imported."""
    no_mocap = {k: v for k, v in logger_columns(Rig(rows=400), later=False).items() if not k.startswith("mocap")}
    path = write_h5(
        tmp_path / "a.h5",
        {
            EXP_A: (logger_columns(Rig(rows=400), later=False), logger_attrs("axial", [3, 6, 7, 8])),
            EXP_B: (no_mocap, logger_attrs("circular", [3, 6, 7, 8], mocap=False)),
        },
    )
    rc, _, err = run_cli(capsys, path, "--all", "--out", tmp_path / "o")
    assert rc == 2 and f"a.h5:{EXP_B}: the log has no mocap columns" in err and "--no-mocap-ok" in err
    assert not (tmp_path / "o").exists()
    rc, out, err = run_cli(capsys, path, "--all", "--out", tmp_path / "o", "--no-mocap-ok")
    assert rc == 0, err
    meta = read_trial(tmp_path / "o" / EXP_B).meta
    assert meta["source"]["archive"]["mocap_enabled"] is False and [f["code"] for f in meta["sanity"]] == [
        "mocap_never_valid"
    ]
