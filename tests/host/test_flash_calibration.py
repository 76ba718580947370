"""``host flash`` of a model over psi: quantised through the calibration record of the board it goes to.

The expected integers are folded here by hand from the float numbers ``model.json`` holds, as
shared/readout_format.md §4 and shared/calibration.md §2 give them (μ_counts = offset + μ_psi / gain,
σ_counts = σ_psi / gain, the ``nearest`` scheme), and hashed with §6's zlib snippet; the record's CRC
with binascii.crc_hqx as shared/eeprom_layout.md says. On the virtual rig (its EEPROM in a file of
this module's own): a record whose gains and offsets are not the nominal ones, the flashed header's
centres and weights, the hash the board reports, θ̂ on the chip against the integers emulated here,
``host info`` before and after the record changes; the record erased: nominal, with a WARNING. A real
board is a pseudo terminal (flash_helpers.FakeBoard: no record) with PlatformIO faked.
"""

from __future__ import annotations

import binascii
import json
import math
import re
import struct
import time
import zlib
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flash_helpers import HEADER, INFO, REPO, FakeBoard, fake_platformio, stated_hash
from pneumarc.bench.board_calibration import erase_calibration, write_calibration
from pneumarc.calibration import Calibration
from pneumarc.cli import main
from pneumarc.device import DeviceInfo, connect
from pneumarc.flash import calibrate
from pneumarc.record.readout_provenance import calibration_notes, header_calibration
from pneumarc.sim.spawn import HostSim, host_sim
from train_helpers import write_synthetic

FIT_DATE = 1_797_811_200  # 2026-12-21 00:00:00 UTC
# P1..P5 as the record stores them: milli-counts and nano-psi per count, none of them nominal
OFFSET_MCOUNTS = [2_700_125, 2_650_500, 2_690_250, 2_640_000, 2_710_750]
GAIN_NPSI = [1_400_000, 1_450_000, 1_380_000, 1_500_000, 1_420_000]
NOMINAL_OFFSET, NOMINAL_GAIN = 0.5 / (6.144 / 32768), 6.144 / 32768 * 30 / 4  # calibration.md §2


def record_calibration(offsets_mcounts: list[int], gains_npsi: list[int]) -> Calibration:
    cal = Calibration.nominal(0)
    for i, (m, g) in enumerate(zip(offsets_mcounts, gains_npsi, strict=True)):
        cal = cal.with_channel(i, m / 1000, g / 1e9)
    return cal


def layout_crc(serial: int, unix_s: int, channels: list[tuple[int, int]]) -> int:
    body = b"PC" + bytes([1, 8]) + struct.pack("<II", serial, unix_s)
    body += b"".join(struct.pack("<iI", offset, gain) for offset, gain in channels)
    return binascii.crc_hqx(body, 0xFFFF)


def by_hand(model_json: Path, offsets: list[float], gains: list[float]) -> dict:
    """shared/readout_format.md §4 with the ``nearest`` rounding, from model.json's numbers."""
    d = json.loads(model_json.read_text())
    sensors, lags = d["sensors"], d["lags"]
    m = len(sensors)
    mean, scale = d["scaler"]["mean"], d["scaler"]["scale"]
    coef, intercept = d["ridge"]["coef"], d["ridge"]["intercept"]
    mu = [[offsets[s] + mean[k * m + i] / gains[s] for k in range(lags)] for i, s in enumerate(sensors)]
    sd = [[scale[k * m + i] / gains[s] for k in range(lags)] for i, s in enumerate(sensors)]
    beta = [[coef[k * m + i] for k in range(lags)] for i in range(m)]
    centres = [min(max(math.floor(sum(row) / lags + 0.5), 0), 32767) for row in mu]
    w = [[1000 * beta[i][k] / sd[i][k] for k in range(lags)] for i in range(m)]
    b = 1000 * (intercept + sum(beta[i][k] * (centres[i] - mu[i][k]) / sd[i][k] for i in range(m) for k in range(lags)))
    shift = max(
        s
        for s in range(31)
        if all(abs(math.floor(v * 2**s + 0.5)) <= 32767 for row in w for v in row)
        and abs(math.floor(b * 2**s + 0.5)) < 2**46
    )
    weights = [[math.floor(v * 2**shift + 0.5) for v in row] for row in w]
    bias = math.floor(b * 2**shift + 0.5)
    blob = struct.pack("<BBB", 2, m, lags) + bytes(sensors) + struct.pack(f"<{m}h", *centres)
    blob += b"".join(struct.pack(f"<{lags}h", *row) for row in weights) + struct.pack("<qB", bias, shift)
    return {
        "sensors": sensors,
        "centres": centres,
        "weights": weights,
        "bias": bias,
        "shift": shift,
        "hash": zlib.crc32(blob),
    }


def banner(text: str) -> str:
    """A header's ``//`` lines as one line of words (the generator wraps them at 120 columns)."""
    return " ".join(word for line in text.splitlines() if line.startswith("//") for word in line[2:].split())


def header_numbers(text: str) -> dict:
    """The constants of a header, read with regexes (not with pneumarc's parser)."""
    code = re.sub(r"//[^\n]*", "", text)

    def array(name: str) -> list[int]:
        return [int(v) for v in re.findall(r"-?\d+", re.search(rf"{name}\[[^=]*\]\s*=\s*\{{(.*?)\}};", code, re.S)[1])]

    lags = int(re.search(r"kReadoutLags = (\d+);", code)[1])
    flat = array("kReadoutWeights")
    return {
        "sensors": array("kReadoutSensors"),
        "centres": array("kReadoutCentreCounts"),
        "weights": [flat[i : i + lags] for i in range(0, len(flat), lags)],
        "bias": int(re.search(r"kReadoutBias = (-?\d+);", code)[1]),
        "shift": int(re.search(r"kReadoutShift = (\d+);", code)[1]),
        "hash": stated_hash(text),
    }


@pytest.fixture(scope="module")
def psi_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ``host train --out`` folder of a model over psi (P1, P2, P4 x 10 lags), not quantised."""
    folder = tmp_path_factory.mktemp("psi_model")
    trial = write_synthetic(folder, "syn", 40.0)
    assert (
        main(["train", str(trial), "--input", "psi", "--sensors", "1,2,4", "--lags", "10", "--out", str(folder / "m")])
        == 0
    )
    assert json.loads((folder / "m" / "model.json").read_text())["input"] == "psi"
    assert not (folder / "m" / "readout_weights.h").exists()
    return folder / "m"


# --- without a rig ---------------------------------------------------------------------------
def test_help_says_a_counts_model_ignores_the_calibration(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["flash", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--calibration {board,nominal}" in out
    assert "A model over counts is flashed as it is: the board's calibration does not change what it computes" in out


@pytest.mark.parametrize("mode", ["board record missing", "--calibration nominal"])
def test_a_real_board_without_a_record_gets_the_nominal_calibration(
    mode: str, psi_model: Path, tmp_path: Path, capsys, ref_wire, monkeypatch
) -> None:
    project = tmp_path / "project"
    (project / "firmware" / "include").mkdir(parents=True)
    (project / "platformio.ini").write_text((REPO / "platformio.ini").read_text())
    (project / "firmware" / "include" / "readout_weights.h").write_text(HEADER.read_text())
    env, log = fake_platformio(tmp_path)
    monkeypatch.setenv("PNEUMARC_PIO", env["PNEUMARC_PIO"])
    monkeypatch.setenv("FAKE_PIO_LOG", env["FAKE_PIO_LOG"])
    want = by_hand(psi_model / "model.json", [NOMINAL_OFFSET] * 5, [NOMINAL_GAIN] * 5)
    board = FakeBoard(ref_wire, want["hash"]).start()  # its info frame: calibration_status missing
    extra = ["--calibration", "nominal"] if mode == "--calibration nominal" else []
    kept_before = sorted((psi_model / "flashed").rglob("*")) if (psi_model / "flashed").exists() else []
    try:
        code = main(["flash", "--project", str(project), "--port", board.path, "--model", str(psi_model), *extra])
    finally:
        board.close()
    out, err = capsys.readouterr()
    assert code == 0, err
    installed = (project / "firmware" / "include" / "readout_weights.h").read_text()
    assert header_numbers(installed) == want
    assert len(log.read_text().splitlines()) == 1
    flashed = psi_model / "flashed" / f"0x{want['hash']:08X}"
    if mode == "board record missing":
        warning = [line for line in err.splitlines() if line.startswith("WARNING")]
        assert len(warning) == 1 and "calibration record is missing" in warning[0] and "NOMINAL" in warning[0]
        assert "psi through calibration: nominal: board record missing" in banner(installed)
        assert (flashed / "readout_weights.h").read_text() == installed
        kept = json.loads((flashed / "flash.json").read_text())
        assert kept["calibration"]["source"] == "nominal: board record missing"
        assert kept["calibration_board"]["status"] == "missing"
        assert kept["calibration_board_after"] == kept["calibration_board"] and kept["warning"] is None
    else:  # the board is not asked: as `host export --calibration nominal`
        kept_after = sorted((psi_model / "flashed").rglob("*")) if (psi_model / "flashed").exists() else []
        assert "WARNING" not in err and kept_after == kept_before, "nothing of the board's is kept"
        assert main(["export", str(psi_model), "--calibration", "nominal"]) == 0
        assert capsys.readouterr().out == installed


def test_a_calibration_the_format_cannot_hold_is_refused_before_building(
    psi_model: Path, tmp_path: Path, capsys, monkeypatch
) -> None:
    steep = replace(  # 1000 psi per count: every weight of P1 beyond int16
        Calibration.nominal(0).with_channel(0, 2666.0, 1000.0), source="board record serial 9, fitted x, crc 0xBEEF"
    )
    info = DeviceInfo({**INFO, "calibration_status": 0, "calibration_serial": 9, "calibration_crc": 0xBEEF})
    monkeypatch.setattr(calibrate, "read_board_calibration", lambda *_a: (steep, info))
    env, log = fake_platformio(tmp_path)
    monkeypatch.setenv("PNEUMARC_PIO", env["PNEUMARC_PIO"])
    monkeypatch.setenv("FAKE_PIO_LOG", env["FAKE_PIO_LOG"])
    project = tmp_path / "project"
    (project / "firmware" / "include").mkdir(parents=True)
    (project / "platformio.ini").write_text((REPO / "platformio.ini").read_text())
    code = main(["flash", "--project", str(project), "--port", "/dev/null", "--model", str(psi_model)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "cannot quantise it through board record serial 9" in err and "exceed int16" in err
    assert not log.exists() and not (project / "firmware" / "include" / "readout_weights.h").exists()


def test_a_record_the_upload_erased_is_a_warning_and_kept_in_flash_json(
    psi_model: Path, tmp_path: Path, capsys, ref_wire, monkeypatch
) -> None:
    """Read valid before the upload (serial 9, crc 0xBEEF), missing after it (as an ISP programmer's chip
    erase leaves the EEPROM): the header was folded through a record the board no longer has."""
    cal = replace(
        record_calibration(OFFSET_MCOUNTS, GAIN_NPSI), source="board record serial 9, fitted 2026-12-21, crc 0xBEEF"
    )
    before = {
        "calibration_status": 0,
        "calibration_serial": 9,
        "calibration_unix_s": FIT_DATE,
        "calibration_crc": 0xBEEF,
    }
    monkeypatch.setattr(calibrate, "read_board_calibration", lambda *_a: (cal, DeviceInfo({**INFO, **before})))
    project = tmp_path / "project"
    (project / "firmware" / "include").mkdir(parents=True)
    (project / "platformio.ini").write_text((REPO / "platformio.ini").read_text())
    env, _log = fake_platformio(tmp_path)
    monkeypatch.setenv("PNEUMARC_PIO", env["PNEUMARC_PIO"])
    monkeypatch.setenv("FAKE_PIO_LOG", env["FAKE_PIO_LOG"])
    want = by_hand(psi_model / "model.json", [m / 1000 for m in OFFSET_MCOUNTS], [g / 1e9 for g in GAIN_NPSI])
    board = FakeBoard(ref_wire, want["hash"]).start()  # after the upload: calibration_status missing
    try:
        code = main(["flash", "--project", str(project), "--port", board.path, "--model", str(psi_model)])
    finally:
        board.close()
    err = capsys.readouterr().err
    assert code == 0, err
    flashed = psi_model / "flashed" / f"0x{want['hash']:08X}"
    warning = [line for line in err.splitlines() if line.startswith("WARNING")]
    assert len(warning) == 1, err
    assert warning[0].startswith(
        "WARNING: the board's calibration record changed while flashing: board record serial 9, crc 0xBEEF "
        "before, board record missing now (did the upload erase the EEPROM?)"
    )
    assert f"host bench calibration --import {flashed / 'flash.json'}" in warning[0]
    kept = json.loads((flashed / "flash.json").read_text())
    assert kept["calibration_board"] == {"status": "valid", "serial": 9, "unix_s": FIT_DATE, "crc": "0xBEEF"}
    assert kept["calibration_board_after"] == {"status": "missing", "serial": 0, "unix_s": 0, "crc": "0x0000"}
    assert kept["warning"] == warning[0]
    assert header_numbers((flashed / "readout_weights.h").read_text()) == want  # quantised through the record before


def test_host_info_compares_the_record_a_header_was_quantised_with() -> None:
    text = "\n".join(
        [
            "//   input:    pressures (psi), psi through calibration: board record serial 7, fitted 2026-12-21",
            "//            00:00:00 UTC, crc 0x1A2B; nominal for S2, S3, S4 (not fitted)",
            "//   fit:      ridge",
        ]
    )
    q = header_calibration(text)
    assert q is not None and (q.serial, q.crc) == (7, 0x1A2B)
    same = {"calibration_status": 0, "calibration_serial": 7, "calibration_crc": 0x1A2B}
    assert calibration_notes(q, same) == [f"readout quantised for psi through: {q.source}"]
    newer = calibration_notes(q, {**same, "calibration_serial": 8, "calibration_crc": 0x3C4D})
    assert newer[1].startswith("WARNING: the readout was quantised with board record serial 7, crc 0x1A2B")
    assert "board record serial 8, crc 0x3C4D" in newer[1]
    fallback = header_calibration(
        "//   input:    pressures (psi), psi through calibration: nominal: board record corrupt"
    )
    assert fallback is not None and fallback.board_status == "corrupt"
    assert calibration_notes(fallback, {**same, "calibration_status": 2})[1:] == []
    assert "NOMINAL" in calibration_notes(fallback, same)[1]
    assert header_calibration("//   input:    raw ADC counts, clamped to 0..32767") is None
    assert calibrate.psi_model(None) is None


# --- the virtual rig -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sim(native, tmp_path_factory: pytest.TempPathFactory) -> Iterator[HostSim]:
    eeprom = tmp_path_factory.mktemp("flash_eeprom") / "board.eeprom"
    with host_sim("--eeprom", str(eeprom), seed=3, cwd=REPO, stop_timeout_s=20.0) as s:
        yield s


def on_chip_matches_emulation(url: str, want: dict) -> int:
    """θ̂ of every telemetry frame whose L lags arrived in a row, against the integers emulated here
    (shared/readout_format.md §1) from the counts the frames carry; returns how many were compared."""
    frames = []
    with connect(url) as device:
        device.command("start_waveform", waveform="circular", pmax_mpsi=8000, duration_ms=0, period_ms=2000)
        end, ping = time.monotonic() + 2.5, 0.0
        while time.monotonic() < end:
            if time.monotonic() > ping:
                device.send("ping")
                ping = time.monotonic() + 0.25
            frames += [f for _, f in device.poll(0.1) if f.type == "telemetry"]
    lags, sensors = len(want["weights"][0]), want["sensors"]
    compared = 0
    for t in range(lags - 1, len(frames)):
        window = frames[t - lags + 1 : t + 1]
        if (
            any(b.time_us - a.time_us != 10_000 for a, b in zip(window, window[1:], strict=False))
            or window[0].time_us < 10_000
        ):
            continue  # a lost frame, or lags from before the reset
        acc = sum(
            want["weights"][i][k] * (min(max(window[-1 - k].fields["adc_counts"][s], 0), 32767) - want["centres"][i])
            for i, s in enumerate(sensors)
            for k in range(lags)
        )
        y = acc + want["bias"]
        q = (y + (1 << (want["shift"] - 1))) >> want["shift"] if want["shift"] else y
        assert window[-1].fields["theta_mdeg"] == max(min(q, 2**31 - 1), -(2**31)), f"frame {t}"
        compared += 1
    spread = np.ptp([f.fields["adc_counts"][sensors[0]] for f in frames])
    print(f"P{sensors[0] + 1} spread {spread} counts over {len(frames)} frames, {compared} compared")
    assert spread > 5, "the waveform moved the pouches"
    return compared


def test_a_psi_model_is_quantised_with_the_boards_record(sim: HostSim, psi_model: Path, capsys, monkeypatch) -> None:
    url = sim.serial_url
    cal = record_calibration(OFFSET_MCOUNTS, GAIN_NPSI)
    with connect(url) as device:
        write_calibration(device, cal, serial=7, unix_s=FIT_DATE)
    channels = list(zip(OFFSET_MCOUNTS, GAIN_NPSI, strict=True)) + [(2_666_667, 0)] * 3
    crc = layout_crc(7, FIT_DATE, channels)

    assert main(["flash", "--port", url, "--model", str(psi_model)]) == 0
    out, err = capsys.readouterr()
    assert "WARNING" not in err, err
    assert f"the board's calibration: board record serial 7, fitted 2026-12-21 00:00:00 UTC, crc 0x{crc:04X}" in out
    want = by_hand(psi_model / "model.json", [m / 1000 for m in OFFSET_MCOUNTS], [g / 1e9 for g in GAIN_NPSI])
    assert f"the board reports weights hash 0x{want['hash']:08X}" in out
    flashed = psi_model / "flashed" / f"0x{want['hash']:08X}"
    text = (flashed / "readout_weights.h").read_text()
    assert header_numbers(text) == want
    assert f"psi through calibration: board record serial 7, fitted 2026-12-21 00:00:00 UTC, crc 0x{crc:04X}" in banner(
        text
    )
    kept = json.loads((flashed / "flash.json").read_text())
    assert kept["calibration_board"] == {"status": "valid", "serial": 7, "unix_s": FIT_DATE, "crc": f"0x{crc:04X}"}
    assert kept["calibration_board_after"] == kept["calibration_board"] and kept["warning"] is None
    assert kept["weights_hash"] == f"0x{want['hash']:08X}"
    assert on_chip_matches_emulation(url, want) > 150

    monkeypatch.setenv("PNEUMARC_HEADERS", str(psi_model / "flashed"))
    assert main(["info", "--port", url]) == 0
    out = capsys.readouterr().out
    assert f"readout provenance: {flashed / 'readout_weights.h'}" in out
    assert "readout quantised for psi through: board record serial 7" in out and "WARNING" not in out
    newer = record_calibration([m + 1000 for m in OFFSET_MCOUNTS], GAIN_NPSI)  # the sensors zeroed again
    with connect(url) as device:
        write_calibration(device, newer, serial=8, unix_s=FIT_DATE + 86_400)
    assert main(["info", "--port", url]) == 0
    out = capsys.readouterr().out
    assert f"WARNING: the readout was quantised with board record serial 7, crc 0x{crc:04X}, an older record" in out
    assert main(["flash", "--port", url, "--model", str(flashed / "readout_weights.h")]) == 0  # the header as it is
    err = capsys.readouterr().err
    assert f"WARNING: the readout was quantised with board record serial 7, crc 0x{crc:04X}, an older record" in err


def test_with_the_record_erased_the_flash_warns_and_uses_nominal(sim: HostSim, psi_model: Path, capsys) -> None:
    with connect(sim.serial_url) as device:
        erase_calibration(device)
    assert main(["flash", "--port", sim.serial_url, "--model", str(psi_model)]) == 0
    out, err = capsys.readouterr()
    warning = [line for line in err.splitlines() if line.startswith("WARNING")]
    assert len(warning) == 1 and "record is missing" in warning[0] and "NOMINAL" in warning[0], err
    want = by_hand(psi_model / "model.json", [NOMINAL_OFFSET] * 5, [NOMINAL_GAIN] * 5)
    assert f"the board reports weights hash 0x{want['hash']:08X}" in out
    flashed = psi_model / "flashed" / f"0x{want['hash']:08X}"
    assert header_numbers((flashed / "readout_weights.h").read_text()) == want
    assert json.loads((flashed / "flash.json").read_text())["calibration"]["source"] == "nominal: board record missing"
    with connect(sim.serial_url) as device:
        assert device.info.fields["weights_hash"] == want["hash"]
