"""``host bench calibration`` on the virtual rig (one rig, its EEPROM in a file of this module's own):
a record stored, read back after a board reset and exported, its CRC the layout's, used for a
trial's psi and named in its metadata; a channel written without a commit reads corrupt; erased,
``host info`` and ``host record`` say NOMINAL. Each test stores the record it starts from."""

from __future__ import annotations

import argparse
import binascii
import io
import json
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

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

    # The trial's own metadata, as host record wrote it: the fit date is its calibration_board's, not today's.
    code, out, err = bench(capsys, rig, tmp_path, "--import", str(tmp_path / "t.json"), "--yes")
    assert code == 0, out + err
    code, _, _ = bench(capsys, rig, tmp_path, "--export", str(tmp_path / "from_trial.json"))
    from_trial = json.loads((tmp_path / "from_trial.json").read_text())
    assert from_trial["board"]["unix_s"] == FIT_DATE and from_trial["board"]["serial"] == serial + 2
    assert [(c["offset_mcounts"], c["gain_npsi_per_count"]) for c in from_trial["stored"]["channels"]] == channels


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
        ({"fitted": [True] * 5}, "calibration: fitted must be a list of 8 (P1, P2, P3, P4, P5, S2, S3, S4), got 5"),
        ({"fitted": [1, 1, 1, 1, 1, 0, 1, 0]}, "calibration: fitted[0] must be true or false, got 1"),
        (
            {"sensor_gain_psi_per_count": ["1.4e-3"] * 5},
            "calibration: sensor_gain_psi_per_count[0] must be a finite number, got '1.4e-3'",
        ),
        (
            {"segment_gain_psi_per_count": [1.4e-3, 1e-3, float("nan")]},  # S4, not fitted: to_record never reads it
            "calibration: segment_gain_psi_per_count[2] must be a finite number, got nan",
        ),
        ({"dac_gain_codes_per_psi": [136.5, float("inf"), 136.5]}, "dac_gain_codes_per_psi[1] must be a finite number"),
        (
            {"segment_offset_counts": [2666.0, 1000.0]},
            "calibration: segment_offset_counts must be a list of 3 (S2..S4)",
        ),
        (
            {"sensor_offset_counts": 2700.0},
            "calibration: sensor_offset_counts must be a list of 5 (P1..P5), got 2700.0",
        ),
        ({"source": 7}, "calibration: source must be text, got 7"),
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


def test_import_takes_the_fit_date_from_a_trials_calibration_board(tmp_path) -> None:
    """A trial's metadata keeps ``calibration`` (Calibration.to_dict) and, beside it at the top level,
    ``calibration_board`` (DeviceInfo.calibration_board), as record/session.py writes them."""
    from pneumarc.bench.calibration_cmd import load_calibration_file
    from pneumarc.device import DeviceInfo

    fitted = {k: v for k, v in json.loads(calibration_file(tmp_path / "fit.json").read_text()).items() if k != "board"}
    for status, code, expected in (("valid", 0, FIT_DATE), ("corrupt", 2, None)):
        info = DeviceInfo(
            {"calibration_status": code, "calibration_serial": 3, "calibration_unix_s": FIT_DATE, "calibration_crc": 1}
        )
        trial = tmp_path / f"{status}.json"
        trial.write_text(
            json.dumps(
                {"trial": {"topology": "sealed"}, "calibration": fitted, "calibration_board": info.calibration_board()}
            )
        )
        cal, unix_s = load_calibration_file(trial)
        assert unix_s == expected, status
        assert cal.sensor_offset_counts == tuple(OFFSETS) and cal.fitted == (True,) * 5 + (False, True, False)


class PromptBoard:
    """Stands in for the Device at a --reset question: each poll waits its timeout and brings one
    telemetry frame of a clock 50 ms on; the pings it is asked for are counted."""

    url = "socket://prompt-board"

    def __init__(self) -> None:
        self.time_us, self.pings = 0, 0

    def poll(self, timeout: float = 0.05, *_args, **_kwargs):
        time.sleep(timeout)
        self.time_us += 50_000
        return [(0.0, SimpleNamespace(type="telemetry", time_us=self.time_us))]

    def keep_alive(self, *_args, **_kwargs) -> None:
        self.pings += 1


@pytest.mark.parametrize(
    ("answer", "refusal"),
    [
        ("y\n", None),
        ("n\n", "not confirmed: the record is as it was (--yes skips the question)"),
        (EOFError(), "not confirmed (no answer at the prompt (end of input): erase the calibration record"),
    ],
)
def test_reset_asks_while_the_board_is_kept_alive(answer, refusal: str | None, monkeypatch, capsys) -> None:
    from pneumarc.bench import board_calibration
    from pneumarc.bench.board_calibration import BoardChannel, BoardRecord
    from pneumarc.bench.calibration_cmd import measure_with
    from pneumarc.errors import PneumaError

    erased = BoardRecord("missing", 0, 0, 0, tuple(BoardChannel(i, -1, 0xFFFFFFFF) for i in range(8)), 4)
    valid = BoardRecord("valid", 4, FIT_DATE, 0x1A2B, tuple(BoardChannel(i, 2_700_000, 1_400_000) for i in range(8)), 4)
    erases: list[object] = []
    monkeypatch.setattr(board_calibration, "read_record", lambda device: valid)
    monkeypatch.setattr(board_calibration, "erase_calibration", lambda device: erases.append(device) or erased)
    prompts: list[str] = []
    board = PromptBoard()

    def slow_operator(prompt: str) -> str:
        prompts.append(prompt)
        time.sleep(0.6)  # more than a 1 s watchdog's quarter, twice over
        pings.append(board.pings)
        if isinstance(answer, BaseException):
            raise answer
        return answer

    pings: list[int] = []
    args = argparse.Namespace(reset=True, import_file=None, export=None, yes=False)
    if refusal is None:
        report, _ = measure_with(slow_operator)(board, args)  # type: ignore[arg-type]
        assert erases == [board] and report.data["action"] == "reset"
    else:  # no, or the end of input: nothing is erased
        with pytest.raises(PneumaError) as e:
            measure_with(slow_operator)(board, args)  # type: ignore[arg-type]
        assert str(e.value).startswith(refusal) and "\n" not in str(e.value)
        assert erases == []
    assert prompts == ["erase the calibration record (serial 4) of the board on socket://prompt-board? [y/N] "]
    assert pings[0] >= 3  # pinged while the operator was still thinking (every poll, 50 ms)
    capsys.readouterr()
