"""``host train`` and ``host export`` as a user runs them: what they print and write, and bad input
as a one-line error with a non-zero exit that leaves every existing file as it was."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pneumarc.cli import main
from pneumarc.train import load, parse_header, train
from pneumarc.train.search import CYCLE_MODEL, MEASURED_CYCLES, readout_cycles
from pneumarc.train.synthetic import synthetic_trial, write_trial
from train_helpers import write_synthetic

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def trial(folder: Path) -> Path:
    return write_synthetic(folder, "good", seconds=50.0, rng=31)


def test_help_names_the_options(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["train", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for word in (
        "--sensors",
        "--lags",
        "--alpha",
        "--out",
        "--json",
        "--search",
        "--bench",
        "--check",
        "--calibration",
        "pouch numbers",
    ):
        assert word in out, word


def test_train_prints_and_writes(trial: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "m"
    assert main(["train", str(trial), "--sensors", "2,3,5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    r = train([trial], (1, 2, 4), 20)
    m = r.metrics
    assert (
        f"train {m['nmse_train']:.6g}, test {m['nmse_test_float']:.6g} (float), test "
        f"{m['nmse_test_fixed']:.6g} (fixed point)" in text
    )
    assert "targets met" in text and "under 2^39" in text and f"0x{r.fixed.hash:08X}" in text
    assert sorted(p.name for p in out.iterdir()) == ["model.json", "readout_weights.h"]
    parsed = parse_header((out / "readout_weights.h").read_text())
    assert parsed.model.sensors == (1, 2, 4)  # pouches 2, 3, 5 are 0-based 1, 2, 4 in the header
    again = load(out)
    x = np.random.default_rng(0).uniform(3000, 9000, size=(50, 60))
    assert np.array_equal(again.float_model.predict(x), r.float_model.predict(x))  # reloads bit for bit
    assert again.fixed == r.fixed


def test_json_summary(trial: Path, capsys) -> None:
    assert main(["train", str(trial), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    r = train([trial])
    for key in (
        "nmse_train",
        "nmse_test_float",
        "nmse_test_fixed",
        "max_abs_delta_deg",
        "nmse_rel_increase",
        "samples_train",
        "samples_test",
    ):
        assert s[key] == r.metrics[key], key
    assert s["sensors"] == [0, 1, 2, 3, 4] and s["pouches"] == ["P1", "P2", "P3", "P4", "P5"] and s["lags"] == 20
    assert s["fixed"]["model"]["hash"] == f"0x{r.fixed.hash:08X}" and s["fixed"]["proof"]["holds"]
    assert s["written"] == [] and s["quantisable"]


def test_existing_outputs_are_kept_unless_overwrite(trial: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "m"
    assert main(["train", str(trial), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["train", str(trial), "--lags", "10", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main(["train", str(trial), "--lags", "10", "--out", str(out), "--overwrite"]) == 0
    assert (out / "readout_weights.h").read_bytes() != before["readout_weights.h"]
    assert not list(out.glob("*.tmp"))


def _variant(
    folder: Path, name: str, seconds: float = 50.0, edit=None, cell: tuple[str, int, str] | None = None
) -> Path:
    """A synthetic trial, its columns edited before writing, or one CSV cell (column, row, text)
    replaced after (TrialWriter never writes "inf": another tool might)."""
    t = synthetic_trial(folder / name, seconds, 7)
    if edit:
        edit(t.ticks)
    write_trial(folder / name, t, overwrite=True)
    if cell:
        csv = folder / f"{name}.csv"
        lines = csv.read_text().splitlines()
        j = lines[0].split(",").index(cell[0])
        row = lines[1 + cell[1]].split(",")
        row[j] = cell[2]
        lines[1 + cell[1]] = ",".join(row)
        csv.write_text("\n".join(lines) + "\n")
    return folder / name


def _set(column: str, rows: slice, value: float):
    def edit(ticks: dict) -> None:
        ticks[column][rows] = value

    return edit


def _steep(ticks: dict) -> None:
    """θ jumps 100 deg whenever pouch 1 moves by one count: a model no int16 weight can hold."""
    rng = np.random.default_rng(1)
    bit = rng.integers(0, 2, len(ticks["t_s"]))
    ticks["count_1"] = 4000.0 + bit
    ticks["theta_deg"] = 100.0 * bit + rng.normal(0, 0.01, len(bit))


BAD = [
    ("short", dict(seconds=15.0), [], "lasts 14.99 s: no longer than the 10 s discarded at each end"),
    ("few_rows", dict(seconds=20.6), ["--lags", "102"], "fewer than the 102 lags of one sample"),
    (
        "nan_count",
        dict(edit=_set("count_3", slice(2000, 2005), np.nan)),
        [],
        "count_3 has 5 missing or infinite values in the rows kept after the margins",
    ),
    (
        "inf_count",
        dict(cell=("count_4", 2500, "inf")),
        [],
        "count_4 has 1 missing or infinite values in the rows kept after the margins (the first, infinite, at row 2500",
    ),
    ("inf_psi", dict(cell=("p2_psi", 3000, "-inf")), ["--input", "psi"], "p2_psi has 1 missing or infinite values"),
    (
        "nan_psi",
        dict(edit=_set("p5_psi", slice(1500, 1600), np.nan)),
        ["--input", "psi"],
        "p5_psi has 100 missing or infinite values",
    ),
    ("inf_theta", dict(cell=("theta_deg", 2100, "inf")), [], "theta_deg has infinite values"),
    ("no_mocap", dict(edit=_set("theta_deg", slice(0, None), np.nan)), [], "only 0 samples with a valid target"),
    (
        "good_for_sensors",
        {},
        ["--sensors", "0,2"],
        "--sensors 0,2: pouch 0 does not exist (the sensing column has P1..P5)",
    ),
    ("good_for_sensors", {}, ["--sensors", "2,6"], "pouch 6 does not exist"),
    ("good_for_sensors", {}, ["--sensors", "2,3,2"], "--sensors 2,3,2: pouch 2 is given more than once"),
    ("good_for_sensors", {}, ["--sensors", "2;3"], "expected pouch numbers 1..5 separated by commas"),
    ("good_for_sensors", {}, ["--lags", "103"], "--lags 103: the firmware's readout holds 1..102 lags"),
    ("good_for_sensors", {}, ["--alpha", "-1"], "--alpha -1.0: expected a finite value >= 0"),
    ("steep", dict(edit=_steep), [], "cannot quantise: W[P1][lag 0]"),
]


@pytest.mark.parametrize(("name", "kwargs", "argv", "message"), BAD, ids=[f"{b[0]}{' '.join(b[2])}" for b in BAD])
def test_bad_input_is_one_line_and_writes_nothing(
    folder: Path, tmp_path: Path, capsys, name: str, kwargs: dict, argv: list[str], message: str
) -> None:
    path = _variant(folder, name, **kwargs)
    out = tmp_path / "out"
    out.mkdir()
    (out / "model.json").write_text("keep me\n")
    (out / "readout_weights.h").write_text("keep me too\n")
    code = main(["train", str(path), *argv, "--out", str(out), "--overwrite"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("host train: error: "), err
    assert message in err, err
    assert (out / "model.json").read_text() == "keep me\n"
    assert (out / "readout_weights.h").read_text() == "keep me too\n"
    assert sorted(p.name for p in out.iterdir()) == ["model.json", "readout_weights.h"]


def test_the_steep_model_names_the_largest_safe_scaling(folder: Path, capsys) -> None:
    path = _variant(folder, "steep", edit=_steep)
    assert main(["train", str(path), "--sensors", "1", "--lags", "1"]) == 2
    err = capsys.readouterr().err
    # θ = 100 deg per count: W = 100,000 mdeg per count at shift 0; 2^-2 brings it to 25,000 < 32,768
    assert "largest safe scaling is shift -2, below the format's minimum of 0" in err, err


def test_a_header_of_an_incompatible_firmware(trial: Path, tmp_path: Path, capsys) -> None:
    old = tmp_path / "readout_weights.h"
    text = (REPO / "firmware" / "include" / "readout_weights.h").read_text()
    old.write_text(text.replace("#define PNEUMARC_WEIGHTS_FORMAT 2", "#define PNEUMARC_WEIGHTS_FORMAT 1"))
    out = tmp_path / "out"
    assert main(["train", str(trial), "--check", str(old), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "weights format 1, made for an incompatible firmware" in err
    assert not out.exists(), "nothing written"
    assert main(["train", str(trial), "--out", str(out)]) == 0
    assert main(["export", str(out), "--check", str(old)]) == 2
    assert "incompatible firmware" in capsys.readouterr().err


def test_missing_things_are_one_line(tmp_path: Path, capsys) -> None:
    for argv, message in (
        (["train"], "give the trials to train on"),
        (["train", str(tmp_path / "nope")], "not found"),
        (["export", str(tmp_path)], "model.json not found"),
        (["train", "--bench", "0"], "--bench 0"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err


def test_a_psi_model_saves_but_writes_no_header(tmp_path: Path, capsys) -> None:
    t = synthetic_trial(tmp_path / "lab", 50.0, 2)
    for i in range(1, 6):
        t.ticks[f"count_{i}"][:] = np.nan
    write_trial(tmp_path / "lab", t)
    out = tmp_path / "m"
    assert main(["train", str(tmp_path / "lab"), "--out", str(out)]) == 0
    assert "no fixed-point model: the model reads pressures (psi)" in capsys.readouterr().out
    assert [p.name for p in out.iterdir()] == ["model.json"]
    assert main(["train", str(tmp_path / "lab"), "--header", str(tmp_path / "h.h")]) == 2
    assert not (tmp_path / "h.h").exists()
    capsys.readouterr()
    assert main(["export", str(out), "--header", str(tmp_path / "h.h"), "--calibration", "nominal"]) == 0
    assert parse_header((tmp_path / "h.h").read_text()).trained


def test_search_prints_nmse_beside_the_cost(trial: Path, capsys) -> None:
    assert main(["train", str(trial), "--search", "--search-lags", "5,20", "--search-max-sensors", "2", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    cands = s["candidates"]
    assert len(cands) == (5 + 10) * 2
    for c in cands[:3] + cands[-3:]:
        r = train([trial], tuple(c["sensors"]), c["lags"])
        assert c["nmse_test_float"] == r.metrics["nmse_test_float"]  # the number `host train` prints
        m, lags = len(c["sensors"]), c["lags"]
        assert c["flash_bytes"] == 2 * m * lags + 3 * m + 18 and c["ram_bytes"] == 20 * lags + 3 * m
    assert [c["cycles"] for c in cands] == sorted(c["cycles"] for c in cands)
    best = float("inf")
    for c in cands:  # the Pareto flag: better than everything cheaper
        assert c["pareto"] == (c["nmse_test_float"] < best)
        best = min(best, c["nmse_test_float"])
    assert main(["train", str(trial), "--search", "--search-lags", "5", "--search-max-sensors", "1"]) == 0
    text = capsys.readouterr().out
    assert "cycles" in text and "flash B" in text and "fitted to the simavr benchmark" in text


def test_the_cycle_model_reproduces_the_measurements() -> None:
    """The fit against the numbers simavr measured; when the benchmark's logs are here (tools/test.sh
    runs it before pytest), against those logs too."""
    for (m, lags), (push, estimate) in MEASURED_CYCLES.items():
        assert readout_cycles(m, lags) == push + estimate
    assert MEASURED_CYCLES[(5, 20)][1] == 3951  # shared/readout_format.md §7, 5 x 20 estimate
    assert 33 < CYCLE_MODEL[1] < 35  # "33 cycles a term" (§7), plus the push's share
    log = REPO / "build" / "simavr" / "bench_atmega2560.log"
    if log.is_file():
        measured = {}
        for line in log.read_text().splitlines():
            parts = line.split()
            if len(parts) == 4 and parts[0] == "cycles" and "," not in parts[1]:
                measured[(parts[1], parts[2])] = int(parts[3])
        for (m, lags), (push, estimate) in MEASURED_CYCLES.items():
            assert measured[(f"{m}x{lags}", "push")] == push and measured[(f"{m}x{lags}", "estimate")] == estimate
