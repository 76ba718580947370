"""The training-range flag on the virtual rig: the firmware and the host agree frame by frame.

The readout is trained on the project's fixture (the twin, sealed, P0 = 2 psi) and its header,
which carries the training range (shared/readout_format.md §8), is compiled into a native board of
its own (the checked-in header is never touched). On a twin charged to the trained P0 the flag
stays clear; on one charged to 1 psi (every pouch about 711 counts lower) it is set on every tick.
Every frame's ``readout_out_of_range`` bit must be what :func:`pneumarc.train.fixed.emulate_range_flag`
computes from the counts the frame carries. Then ``host record`` and ``host info`` against that board
must show where its readout came from, ``host monitor`` which pouches left the range, and the
trial's metadata how many ticks were flagged.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pneumarc import wire
from pneumarc.cli import main
from pneumarc.sim.spawn import package_env
from pneumarc.train import generate_header, parse_header, train
from record_helpers import running_rig
from sim_helpers import build_native_board, circular_trial, run_trial

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "shared" / "fixtures" / "vrig_sealed_p2_circular"
OUT_BIT = int(wire.Status.readout_out_of_range)


@pytest.fixture(scope="module")
def ranged_board(native: list[str], tmp_path_factory: pytest.TempPathFactory):
    """(board command, include folder, parsed header) of a native board built with the fixture's readout."""
    folder = tmp_path_factory.mktemp("range_board")
    include = folder / "include"
    include.mkdir()
    text = generate_header(train([FIXTURE]))
    (include / "readout_weights.h").write_text(text)
    out = folder / "build"
    build_native_board(include, out)
    parsed = parse_header(text)
    assert parsed.input_range is not None
    return [str(out / "libboard_native.so")], include, parsed


@pytest.mark.parametrize(("p0_psi", "flagged"), [(2.0, "almost never"), (1.0, "always")])
def test_the_firmware_flags_exactly_the_ticks_the_host_emulation_flags(
    ranged_board, p0_psi: float, flagged: str
) -> None:
    board, _, parsed = ranged_board
    trial = run_trial(
        board, "native", circular_trial(0.5, 20.5), topology="sealed", p0_psi=p0_psi, seed=6, limit_s=240.0
    )
    info = trial.info.fields
    assert info["weights_hash"] == parsed.hash and info["readout_range_check"] == 1
    tel = trial.telemetry
    assert np.all(np.diff([f.time_us for f in tel]) == 10_000), "one frame per tick since the reset"
    counts = np.array([f.fields["adc_counts"] for f in tel])
    got = (np.array([f.fields["status"] for f in tel]) & OUT_BIT) != 0
    want, _, _ = parsed.input_range.flags(counts, parsed.model.lags)
    bad = np.flatnonzero(got != want)
    assert bad.size == 0, f"{bad.size} of {len(tel)} frames differ, the first at tick {bad[0] + 1}"
    share = got[1000:].mean()  # from 10 s on, as the paper discards the start
    print(f"\nP0 {p0_psi:g} psi: {100 * share:.2f} % of {len(got) - 1000} ticks flagged out of the training range")
    if flagged == "always":
        assert got[1:].all(), "1 psi below the trained P0 is outside the range from the first tick on"
    else:
        assert share < 0.02 and not want[1000:].all()


def test_host_info_monitor_and_record_show_the_readouts_provenance_and_the_flag(
    ranged_board, tmp_path, capsys, monkeypatch
) -> None:
    """host info and host record run host's main() in this process (a subprocess adds only its
    imports); host monitor a subprocess (its terminal view writes to the sys.stdout of its import)."""
    board, include, parsed = ranged_board
    monkeypatch.setenv("PNEUMARC_HEADERS", str(include / "readout_weights.h"))
    out = tmp_path / "far"

    def host(*argv: str) -> tuple[int, str, str]:
        capsys.readouterr()
        code = main(list(argv))
        return (code, *capsys.readouterr())

    with running_rig(command=board, mocap=False, p0_psi=1.0) as run:
        info = host("info", "--port", run.port)
        done = subprocess.run(
            [sys.executable, "-m", "pneumarc.cli", "monitor", "--port", run.port, "--duration", "1", "--no-plot"],
            capture_output=True,
            text=True,
            timeout=60,
            env=package_env(),
        )
        mon = (done.returncode, done.stdout, done.stderr)
        rec = host(
            "record",
            "--port",
            run.port,
            "--out",
            str(out),
            "--no-progress",
            "--duration",
            "2",
            "--topology",
            "sealed",
            "--p0",
            "1",
        )
    assert info[0] == 0, info[2]
    assert "readout range check: on" in info[1]
    assert f"readout provenance: {include / 'readout_weights.h'} (hash 0x{parsed.hash:08X}), trained on:" in info[1]
    assert parsed.provenance[0] in info[1] and "P0 2 psi" in parsed.provenance[0]
    assert mon[0] == 0, mon[2]
    shown = [line for line in mon[1].splitlines() if "θ̂" in line]
    assert shown and all(
        "OUT OF TRAINING RANGE (P1 below, P2 below, P3 below, P4 below, P5 below)" in line for line in shown
    ), mon[1][-500:]
    assert rec[0] == 0, rec[2]
    meta = json.loads(out.with_suffix(".json").read_text())
    r = meta["readout"]
    assert r["range_check"] is True and r["weights_hash"] == f"0x{parsed.hash:08X}"
    assert r["trained_on"] == list(parsed.provenance)
    assert r["input_range"]["min_counts"] == list(parsed.input_range.min_counts)
    ticks = pd.read_csv(out.with_suffix(".csv"))
    flagged = int(((ticks["status"].to_numpy() & OUT_BIT) != 0).sum())
    assert meta["counts"]["readout_out_of_range_ticks"] == flagged == len(ticks) > 200


def test_the_default_board_flags_a_rig_far_from_its_trained_p0(native: list[str]) -> None:
    # the case: the checked-in readout (trained at P0 = 2 psi) on a twin charged to 3 psi
    from pneumarc.record.readout_provenance import describe, find_readout

    header = parse_header((REPO / "firmware" / "include" / "readout_weights.h").read_text())
    assert header.input_range is not None, "the default header carries its training range"
    trial = run_trial(native, "native", circular_trial(0.5, 5.5), topology="sealed", p0_psi=3.0, seed=7, limit_s=120.0)
    info = trial.info.fields
    assert info["weights_hash"] == header.hash and info["readout_range_check"] == 1
    tel = trial.telemetry
    counts = np.array([f.fields["adc_counts"] for f in tel])
    got = (np.array([f.fields["status"] for f in tel]) & OUT_BIT) != 0
    assert np.array_equal(got, header.input_range.flags(counts, header.model.lags)[0]) and got[1:].all()
    known = find_readout(info["weights_hash"], environ={})
    assert known is not None and known.input_range == header.input_range
    assert describe(info, known)[0].startswith("readout range check: on")
