"""``host bench calibration`` on the virtual rig (one rig, its EEPROM in a file of this module's own):
a record stored, read back after a board reset and exported, its CRC the layout's, used for a
trial's psi and named in its metadata; a channel written without a commit reads corrupt; erased,
``host info`` and ``host record`` say NOMINAL. Each test stores the record it starts from."""

from __future__ import annotations

import binascii
import io
import json
import struct
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from pneumarc.cli import main
from pneumarc.device import connect
from record_helpers import RigRun, running_rig

FIT_DATE = 1_797_811_200  # 2026-12-21 00:00:00 UTC
# P1..P5 and S3 fitted; numbers whose milli-counts and nano-psi are exact by hand.
OFFSETS = [2700.125, 2650.5, 2666.0, 2690.25, -12.5]
GAINS = [1.4e-3, 1.41e-3, 1.40625e-3, 1.5e-3, 2.0e-3]
OFFSET_MCOUNTS = [2_700_125, 2_650_500, 2_666_000, 2_690_250, -12_500]
GAIN_NPSI = [1_400_000, 1_410_000, 1_406_250, 1_500_000, 2_000_000]
S3 = (1000.0, 1.0e-3, 1_000_000, 1_000_000)  # offset counts, gain psi/count, stored mcounts, stored npsi
NOMINAL_MCOUNTS, NOMINAL_NPSI = 2_666_667, 1_406_250  # eeprom_layout.md


@pytest.fixture(scope="module")
def rig(native, tmp_path_factory) -> Iterator[RigRun]:
    eeprom = tmp_path_factory.mktemp("eeprom") / "board.eeprom"
    with running_rig(mocap=False, eeprom_path=eeprom) as run:
        yield run


def calibration_file(path: Path) -> Path:
    """A calibration as an export holds it (the nominal numbers with six channels fitted), dated FIT_DATE."""
    nominal = 2666.6666666666665, 1.40625e-3
    data = {
        "sensor_offset_counts": OFFSETS,
        "sensor_gain_psi_per_count": GAINS,
        "segment_offset_counts": [nominal[0], S3[0], nominal[0]],
        "segment_gain_psi_per_count": [nominal[1], S3[1], nominal[1]],
        "fitted": [True] * 5 + [False, True, False],
        "source": "a test fit",
        "board": {"status": "valid", "unix_s": FIT_DATE},
    }
    path.write_text(json.dumps(data))
    return path


def layout_crc(serial: int, unix_s: int, channels: list[tuple[int, int]]) -> int:
    """eeprom_layout.md: CRC-16/CCITT-FALSE over bytes 0..75 (magic "PC", version 1, 8 channels, serial, date, ...)."""
    body = b"PC" + bytes([1, 8]) + struct.pack("<II", serial, unix_s)
    body += b"".join(struct.pack("<iI", offset, gain) for offset, gain in channels)
    assert len(body) == 76
    return binascii.crc_hqx(body, 0xFFFF)


def bench(capsys, run: RigRun, tmp_path: Path, *args: str) -> tuple[int, str, str]:
    code = main(["bench", "calibration", "--port", run.port, "--out", str(tmp_path / "bench"), *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def record(capsys, run: RigRun, out: Path) -> tuple[dict, str]:
    code = main(["record", "--port", run.port, "--out", str(out), "--duration", "0.5", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 0, err
    return json.loads(out.with_suffix(".json").read_text()), err


def test_a_stored_record_reads_back_after_a_reset_and_calibrates_a_trial(rig: RigRun, capsys, tmp_path) -> None:
    code, out, err = bench(capsys, rig, tmp_path, "--import", str(calibration_file(tmp_path / "fit.json")), "--yes")
    assert code == 0, out + err
    assert out.startswith("calibration: board record serial ") and "WARNING" not in out

    rig.rig.reset_board()
    time.sleep(0.3)
    code, out, err = bench(capsys, rig, tmp_path, "--export", str(tmp_path / "export.json"))
    assert code == 0, out + err
    exported = json.loads((tmp_path / "export.json").read_text())
    board = exported["board"]
    serial = board["serial"]
    stored = [(c["offset_mcounts"], c["gain_npsi_per_count"]) for c in exported["stored"]["channels"]]
    channels = [
        *zip(OFFSET_MCOUNTS, GAIN_NPSI, strict=True),
        (NOMINAL_MCOUNTS, 0),
        (S3[2], S3[3]),
        (NOMINAL_MCOUNTS, 0),
    ]
    assert stored == channels
    assert board["status"] == "valid" and board["unix_s"] == FIT_DATE and serial >= 1
    assert board["crc"] == f"0x{layout_crc(serial, FIT_DATE, channels):04X}"
    assert exported["sensor_offset_counts"] == OFFSETS and exported["sensor_gain_psi_per_count"] == GAINS
    assert exported["segment_offset_counts"][1] == S3[0] and exported["segment_gain_psi_per_count"][1] == S3[1]
    assert exported["fitted"] == [True] * 5 + [False, True, False]
    assert exported["source"].startswith(f"board record serial {serial}, fitted 2026-12-21 00:00:00 UTC, crc ")
    assert exported["source"].endswith("; nominal for S2, S4 (not fitted)")

    meta, err = record(capsys, rig, tmp_path / "t")
    assert "WARNING" not in err, err
    assert meta["calibration"]["sensor_offset_counts"] == OFFSETS
    assert meta["calibration"]["sensor_gain_psi_per_count"] == GAINS
    assert meta["calibration_board"] == {"status": "valid", "serial": serial, "unix_s": FIT_DATE, "crc": board["crc"]}
    assert meta["firmware"]["calibration_status"] == "valid"
    # The psi columns are gain * (counts - offset) with these numbers (first row; written to 5 decimals).
    rows = (tmp_path / "t.csv").read_text().splitlines()
    head = rows[0].split(",")
    first = dict(zip(head, rows[1].split(","), strict=True))
    for i in (0, 4):
        psi = GAINS[i] * (int(first[f"count_{i + 1}"]) - OFFSETS[i])
        assert float(first[f"p{i + 1}_psi"]) == pytest.approx(psi, abs=1e-5)

    code, _, _ = bench(capsys, rig, tmp_path, "--import", str(tmp_path / "fit.json"), "--yes")
    assert code == 0
    code, _, _ = bench(capsys, rig, tmp_path, "--export", str(tmp_path / "again.json"))
    assert json.loads((tmp_path / "again.json").read_text())["board"]["serial"] == serial + 1  # the next fit counts up


def test_an_uncommitted_channel_is_corrupt_and_an_erased_record_is_nominal_loudly(
    rig: RigRun, capsys, tmp_path, monkeypatch
) -> None:
    code, _, _ = bench(capsys, rig, tmp_path, "--import", str(calibration_file(tmp_path / "fit.json")), "--yes")
    assert code == 0
    with connect(rig.port) as device:  # a channel written, never committed: the CRC no longer matches
        device.request("set_calibration", "ack", busy_retry_s=2.0, channel=0, offset_mcounts=1, gain_npsi_per_count=2)
    code, out, _ = bench(capsys, rig, tmp_path, "--show")
    assert code == 1 and out.startswith("WARNING: calibration: board record corrupt")
    assert out.strip().splitlines()[-1] == "bench calibration: FAIL (1 of 9 checks: record)"

    monkeypatch.setattr("sys.stdin", io.StringIO("n\n"))
    code, _, err = bench(capsys, rig, tmp_path, "--reset")
    assert code == 2 and "not confirmed: the record is as it was" in err, err
    code, out, err = bench(capsys, rig, tmp_path, "--reset", "--yes")
    assert code == 0, out + err  # missing: SKIP, not a failure
    assert out.startswith("WARNING: calibration: board record missing: the host uses the NOMINAL calibration")

    code = main(["info", "--port", rig.port])
    out = capsys.readouterr().out
    assert code == 0 and "WARNING: calibration: board record missing: counts become psi through the NOMINAL" in out

    meta, err = record(capsys, rig, tmp_path / "t")
    assert err.startswith("WARNING: calibration: board record missing"), err
    assert meta["calibration"]["source"] == "nominal: board record missing"
    assert meta["calibration"]["sensor_offset_counts"] == [2666.6666666666665] * 5  # 0.5 V / 187.5 uV
    assert meta["calibration"]["fitted"] == [False] * 8
    assert meta["calibration_board"] == {"status": "missing", "serial": 0, "unix_s": 0, "crc": "0x0000"}


# --- without a rig: the file --import reads, and what it refuses ----------------------------------
def test_import_reads_an_export_or_a_trials_metadata_with_the_fit_date(tmp_path) -> None:
    from pneumarc.bench.calibration_cmd import load_calibration_file

    cal, unix_s = load_calibration_file(calibration_file(tmp_path / "fit.json"))
    assert unix_s == FIT_DATE and cal.sensor_offset_counts == tuple(OFFSETS) and cal.fitted[6]
    assert cal.to_record()[:5] == list(zip(OFFSET_MCOUNTS, GAIN_NPSI, strict=True))
    trial = tmp_path / "t.json"
    trial.write_text(
        json.dumps({"format": "pneumarc-trial", "calibration": json.loads((tmp_path / "fit.json").read_text())})
    )
    assert load_calibration_file(trial)[0] == cal


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            {"sensor_gain_psi_per_count": [1.4e-3, -1e-3, 1.4e-3, 1.4e-3, 1.4e-3]},
            "calibration P2: gain -0.001 psi/count",
        ),
        (
            {"sensor_offset_counts": [2700.0, 2700.0, 40000.0, 2700.0, 2700.0]},
            "calibration P3: offset 40000 counts is outside",
        ),
        ({"colour": "blue"}, "calibration: "),
    ],
)
def test_import_refuses_what_the_record_cannot_hold_in_one_line(tmp_path, edit: dict, message: str) -> None:
    from pneumarc.bench.calibration_cmd import load_calibration_file
    from pneumarc.errors import PneumaError

    path = calibration_file(tmp_path / "fit.json")
    path.write_text(json.dumps({**json.loads(path.read_text()), **edit}))
    with pytest.raises(PneumaError) as e:
        load_calibration_file(path)[0].to_record()
    assert message in str(e.value) and "\n" not in str(e.value)
