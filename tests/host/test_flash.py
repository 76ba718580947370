"""``host flash``: onto a board (PlatformIO faked, or the offline build that cannot upload), into a
virtual rig, and every bad input as one line with nothing overwritten.

A real board is a pseudo terminal whose other end sends info frames made by the reference encoder
of tools/make_golden.py (``FakeBoard``); PlatformIO is a stand-in (``$PNEUMARC_PIO``) that records
what header was installed while it ran, or the repository's offline PlatformIO in a copy of the
project (whose platform builds but has no uploader). The expected hashes are those the headers
state, read with a regex. The checked-in firmware/include/readout_weights.h is never written:
the real-board tests use a copy of the project (``--project``), and a virtual rig's flash must not
touch it (checked).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flash_helpers import HEADER, REPO, TEST_WEIGHTS, FakeBoard, fake_platformio, host, host_sim, stated_hash
from pneumarc import wire
from pneumarc.cli import main
from pneumarc.device import connect
from pneumarc.flash import build as flash_build
from pneumarc.flash.header import read_header
from pneumarc.sim.board import ReflashableCommand
from pneumarc.sim.rig import VirtualRig
from sim_helpers import build_native_board
from train_helpers import write_synthetic

ALL5 = TEST_WEIGHTS / "all5" / "readout_weights.h"
P1P2P5 = TEST_WEIGHTS / "p1p2p5" / "readout_weights.h"


def one_line_error(capsys, argv: list[str]) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("host flash: error: ") and err.count("\n") == 1, err
    return err


@pytest.fixture
def project(tmp_path: Path) -> Path:
    """A PneumaRC project as far as ``host flash`` reads it: platformio.ini and the header."""
    folder = tmp_path / "project"
    (folder / "firmware" / "include").mkdir(parents=True)
    shutil.copy(REPO / "platformio.ini", folder / "platformio.ini")
    shutil.copy(HEADER, folder / "firmware" / "include" / "readout_weights.h")
    return folder


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ``host train --out`` folder (a synthetic trial, 5 x 20)."""
    folder = tmp_path_factory.mktemp("flash_model")
    trial = write_synthetic(folder, "syn", 60.0)
    assert main(["train", str(trial), "--out", str(folder / "model")]) == 0
    return folder / "model"


def installed(project: Path) -> bytes:
    return (project / "firmware" / "include" / "readout_weights.h").read_bytes()


def calls(log: Path) -> list[dict]:
    return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []


# --- a real board ----------------------------------------------------------------------------
def test_help_names_the_options(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["flash", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for word in ("--model", "--port", "--env", "--project", "megaatmega2560", "socket://", "PNEUMARC_PIO"):
        assert word in out


def test_flash_installs_builds_uploads_and_checks_the_hash(
    project: Path, model: Path, tmp_path: Path, capsys, monkeypatch, ref_wire
) -> None:
    env, log = fake_platformio(tmp_path)
    monkeypatch.setenv("PNEUMARC_PIO", env["PNEUMARC_PIO"])
    monkeypatch.setenv("FAKE_PIO_LOG", env["FAKE_PIO_LOG"])
    before = installed(project)
    new = (model / "readout_weights.h").read_text()
    board = FakeBoard(ref_wire, stated_hash(new)).start()
    try:
        assert main(["flash", "--project", str(project), "--port", board.path, "--model", str(model)]) == 0
    finally:
        board.close()
    out = capsys.readouterr().out
    assert f"flashed megaatmega2560 on {board.path}: the board reports weights hash 0x{stated_hash(new):08X}" in out
    (call,) = calls(log)
    assert call["args"] == [
        "run",
        "-d",
        str(project),
        "-e",
        "megaatmega2560",
        "-t",
        "upload",
        "--upload-port",
        board.path,
    ]
    assert call["header"] == new, "PlatformIO built the new header"
    assert installed(project) == new.encode(), "the new header stays installed"
    assert (project / "build" / "flash" / "previous_readout_weights.h").read_bytes() == before


def test_a_board_that_reports_another_hash_is_an_error(
    project: Path, model: Path, tmp_path: Path, capsys, monkeypatch, ref_wire
) -> None:
    env, _ = fake_platformio(tmp_path)
    for key in ("PNEUMARC_PIO", "FAKE_PIO_LOG"):
        monkeypatch.setenv(key, env[key])
    old_hash = stated_hash(HEADER.read_text())
    board = FakeBoard(ref_wire, old_hash).start()  # the upload did not take
    try:
        err = one_line_error(capsys, ["flash", "--project", str(project), "--port", board.path, "--model", str(model)])
    finally:
        board.close()
    new_hash = stated_hash((model / "readout_weights.h").read_text())
    assert f"reports weights hash 0x{old_hash:08X} after flashing, the header 0x{new_hash:08X}" in err


def test_a_failed_build_puts_the_previous_header_back(
    project: Path, model: Path, tmp_path: Path, capsys, monkeypatch, ref_wire
) -> None:
    env, log = fake_platformio(tmp_path, "fail")
    for key in ("PNEUMARC_PIO", "FAKE_PIO_LOG", "FAKE_PIO_MODE"):
        monkeypatch.setenv(key, env[key])
    before = installed(project)
    board = FakeBoard(ref_wire, 0)
    try:
        err = one_line_error(capsys, ["flash", "--project", str(project), "--port", board.path, "--model", str(model)])
    finally:
        board.close()
    assert "failed: firmware/lib/pneumarc_core/src/readout.cpp:42:7: error: 'kReadoutWeights' was not declared" in err
    assert "the previous header is back in place" in err and "build/flash/pio.log" in err
    assert [c["header"] for c in calls(log)] == [(model / "readout_weights.h").read_text()]
    assert installed(project) == before


@pytest.mark.parametrize("where", ["model folder", "header file"])
def test_a_header_of_an_incompatible_firmware_is_refused_before_anything(
    project: Path, tmp_path: Path, capsys, monkeypatch, where: str
) -> None:
    env, log = fake_platformio(tmp_path)
    for key in ("PNEUMARC_PIO", "FAKE_PIO_LOG"):
        monkeypatch.setenv(key, env[key])
    v3 = ALL5.read_text().replace("#define PNEUMARC_WEIGHTS_FORMAT 2", "#define PNEUMARC_WEIGHTS_FORMAT 3")
    folder = tmp_path / "old"
    folder.mkdir()
    (folder / "readout_weights.h").write_text(v3)
    given = folder if where == "model folder" else folder / "readout_weights.h"
    before = installed(project)
    for port in ("/dev/ttyPNEUMARC-NOPE", "socket://127.0.0.1:9"):  # refused before the port is looked at
        err = one_line_error(capsys, ["flash", "--project", str(project), "--port", port, "--model", str(given)])
        assert "weights format 3, made for an incompatible firmware" in err
    assert installed(project) == before and not calls(log)


def test_a_header_whose_hash_is_not_its_numbers_is_refused(project: Path, tmp_path: Path, capsys) -> None:
    text = ALL5.read_text()
    bad = tmp_path / "readout_weights.h"
    bad.write_text(text.replace(f"0x{stated_hash(text):08X}u", "0x12345678u"))
    err = one_line_error(capsys, ["flash", "--project", str(project), "--port", "/dev/null", "--model", str(bad)])
    assert "kReadoutWeightsHash is 0x12345678 but its numbers hash to" in err


def test_no_platformio(project: Path, model: Path, capsys, monkeypatch, ref_wire) -> None:
    monkeypatch.delenv("PNEUMARC_PIO", raising=False)
    monkeypatch.setattr(shutil, "which", lambda _name: None)
    monkeypatch.setattr(flash_build, "_has_module", lambda _name: False)
    before = installed(project)
    board = FakeBoard(ref_wire, 0)
    try:
        for env in ("megaatmega2560", "offline_megaatmega2560"):
            err = one_line_error(
                capsys, ["flash", "--project", str(project), "--env", env, "--port", board.path, "--model", str(model)]
            )
            assert "PlatformIO is not installed" in err and "pip install platformio" in err
    finally:
        board.close()
    assert installed(project) == before


def test_a_platformio_override_that_is_not_a_command(project: Path, model: Path, capsys, monkeypatch) -> None:
    monkeypatch.setenv("PNEUMARC_PIO", "pio-that-does-not-exist run")
    err = one_line_error(capsys, ["flash", "--project", str(project), "--port", "/dev/null", "--model", str(model)])
    assert "$PNEUMARC_PIO is 'pio-that-does-not-exist run', but pio-that-does-not-exist is not a command" in err


def test_no_board(project: Path, model: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    env, log = fake_platformio(tmp_path)
    for key in ("PNEUMARC_PIO", "FAKE_PIO_LOG"):
        monkeypatch.setenv(key, env[key])
    before = installed(project)
    err = one_line_error(
        capsys, ["flash", "--project", str(project), "--port", "/dev/ttyPNEUMARC-NOPE", "--model", str(model)]
    )
    assert "/dev/ttyPNEUMARC-NOPE" in err and "`host ports` lists the serial ports here" in err
    monkeypatch.delenv("PNEUMARC_PORT", raising=False)
    monkeypatch.setattr("pneumarc.ports.list_ports", lambda: [])
    err = one_line_error(capsys, ["flash", "--project", str(project), "--model", str(model)])
    assert "no Arduino found (serial ports: none)" in err
    err = one_line_error(capsys, ["flash", "--project", str(project), "--port", "loop://", "--model", str(model)])
    assert "PlatformIO uploads to a serial device" in err
    assert installed(project) == before and not calls(log)


def test_not_a_project(model: Path, tmp_path: Path, capsys) -> None:
    err = one_line_error(capsys, ["flash", "--project", str(tmp_path), "--port", "/dev/null", "--model", str(model)])
    assert "not a PneumaRC PlatformIO project" in err
    err = one_line_error(capsys, ["flash", "--model", str(tmp_path / "nothing-here")])
    assert "not found" in err


def test_a_model_folder_its_model_json_and_its_header_are_the_same_header(model: Path) -> None:
    text = (model / "readout_weights.h").read_text()
    for given in (model, model / "model.json", model / "readout_weights.h"):
        h = read_header(given)
        assert h.text == text and h.hash == stated_hash(text), given
    (model / "readout_weights.h").rename(model / "moved.h")  # a folder with only model.json: exported again
    try:
        assert read_header(model).text == text
    finally:
        (model / "moved.h").rename(model / "readout_weights.h")


def test_the_build_log_names_what_went_wrong() -> None:
    ld = (
        "Linking .pio/build/offline_uno/firmware.elf\n/usr/lib/gcc/avr/5.4.0/../../../avr/bin/ld: address 0x800d1f "
        "of .pio/build/offline_uno/firmware.elf section `.bss' is not within region `data'\n"
        "collect2: error: ld returned 1 exit status\n*** [.pio/build/offline_uno/firmware.elf] Error 1\n"
        "==================== [FAILED] Took 2.01 seconds ====================\n"
    )
    assert flash_build.last_error_line(ld) == (
        "ld: address 0x800d1f of .pio/build/offline_uno/firmware.elf section `.bss' is not within region `data'"
    )
    assert flash_build.last_error_line("make: *** [x] Error 2\nsomething else\n") == "something else"
    assert flash_build.last_error_line("") == "no output"


# --- a real PlatformIO build (offline), which builds but has no uploader ---------------------
@pytest.fixture(scope="module")
def pio_project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("avr-gcc") is None:
        pytest.skip("avr-gcc is not installed (tools/setup.sh installs it)")
    folder = tmp_path_factory.mktemp("pio_project")
    for part in ("platformio.ini", "firmware", "platforms"):
        (shutil.copytree if (REPO / part).is_dir() else shutil.copy)(REPO / part, folder / part)
    return folder


def test_offline_platformio_builds_the_header_but_cannot_upload(pio_project: Path, model: Path, capsys) -> None:
    before = installed(pio_project)
    master, slave = os.openpty()
    try:
        err = one_line_error(
            capsys,
            [
                "flash",
                "--project",
                str(pio_project),
                "--env",
                "offline_megaatmega2560",
                "--port",
                os.ttyname(slave),
                "--model",
                str(model),
            ],
        )
    finally:
        os.close(master)
        os.close(slave)
    assert "Error: offline_megaatmega2560 only builds (no upload tool offline)" in err
    assert "the previous header is back in place" in err
    assert installed(pio_project) == before
    log = (pio_project / "build" / "flash" / "pio.log").read_text()
    assert "Linking" in log and "firmware.hex" in log, "the new header built before the upload failed"


def test_a_model_too_big_for_the_uno_does_not_link(pio_project: Path, tmp_path: Path, capsys) -> None:
    trial = write_synthetic(tmp_path, "syn", 60.0)
    assert main(["train", str(trial), "--lags", "102", "--out", str(tmp_path / "big")]) == 0
    capsys.readouterr()
    before = installed(pio_project)
    master, slave = os.openpty()
    try:
        err = one_line_error(
            capsys,
            [
                "flash",
                "--project",
                str(pio_project),
                "--env",
                "offline_uno",
                "--port",
                os.ttyname(slave),
                "--model",
                str(tmp_path / "big"),
            ],
        )
    finally:
        os.close(master)
        os.close(slave)
    # 5 x 102 lags of history (5 x 204 int16 = 2,040 bytes) do not fit the Uno's 2 KB of RAM
    assert "not within region `data'" in err or "overflow" in err, err
    assert installed(pio_project) == before


# --- the virtual rig -------------------------------------------------------------------------
@pytest.mark.parametrize("image_name", ["libboard_native.so", "board_native"], ids=["library", "process"])
def test_a_reset_starts_the_board_again_from_a_replaced_image(
    image_name: str, native: list[str], tmp_path: Path
) -> None:
    """A ReflashableCommand's board restarts from its image at the next reset when the image changed,
    at the rig's current simulated time, with the faults in force; an unchanged image is not restarted.
    The same for the native board loaded in the rig's process and for the native board process."""
    source = Path(native[0]).with_name(image_name)
    if not source.exists():
        pytest.skip(f"{source} is not built (make -C sim native builds it)")
    image = tmp_path / "flash" / image_name
    image.parent.mkdir()
    shutil.copy2(source, image)
    rig = VirtualRig(
        "native",
        "sealed",
        2.0,
        seed=3,
        command=ReflashableCommand([str(image)], [image]),
        mocap=None,
        log=lambda _line: None,
    )
    rig.start()
    try:
        with connect(rig.serial_url) as device:
            assert device.info.fields["weights_hash"] == stated_hash(HEADER.read_text())
        with connect(rig.serial_url) as device:  # a reset with the same image: no restart
            assert device.info.fields["weights_hash"] == stated_hash(HEADER.read_text())
        assert rig.board.reloads == 0
        rig.nack(0x49)  # ADS1115 #1 (P5) stops answering, and stays so across the restart
        built = build_native_board(ALL5.parent, tmp_path / "build", image_name)
        staged = image.with_name("staged")
        shutil.copy2(built, staged)
        os.replace(staged, image)
        time.sleep(0.3)
        assert rig.board.reloads == 0, "a new image waits for a reset, as an Arduino's does"
        before_us = rig.sim_us
        with connect(rig.serial_url) as device:
            assert device.info.fields["weights_hash"] == stated_hash(ALL5.read_text())
            telemetry = []
            while len(telemetry) < 30:
                telemetry += [f for _, f in device.poll(0.5) if f.type == "telemetry"]
            after_us = rig.sim_us
        assert rig.board.reloads == 1 and rig.board.base_us >= before_us
        adc1 = int(wire.FLAGS["faults"].adc1_error)
        assert all(f.fields["faults"] & adc1 for f in telemetry[5:]), "the NACK fault was applied to the new board"
        # The reset came after before_us, so a clock that starts over at it reads at most the
        # simulated time since then; one that ran from the rig's start would read more. (How
        # far into it the first frame comes depends on the load: a boot frame lost to a slow
        # open() costs the host a second before it asks for info.)
        assert before_us > 0 and telemetry[-1].time_us <= after_us - before_us, "device time starts over at the reset"
    finally:
        rig.close()


def run_main(capsys, *argv: str) -> tuple[int, str, str]:
    """``host ARGV`` in this process (the package is imported already): (exit code, stdout, stderr)."""
    capsys.readouterr()
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("backend", ["native", "avr"])
def test_host_flash_into_host_sim(backend: str, request: pytest.FixtureRequest, capsys) -> None:
    """``host sim`` and the successful ``host flash`` are the commands a user runs, in subprocesses;
    the refusals and ``host info`` run in this process (main(), the same code after the import)."""
    request.getfixturevalue(backend)  # skips, saying why, when that board cannot be built here
    header_before, board_before = HEADER.read_bytes(), (REPO / "build" / "sim" / "libboard_native.so").read_bytes()
    with host_sim("--backend", backend) as (port, _mocap, proc):
        entry = json.loads((REPO / "build" / "sim" / "rigs" / f"{port.rsplit(':', 1)[1]}.json").read_text())
        assert entry["pid"] == proc.pid and entry["backend"] == backend
        image = Path(entry["images"][0])
        stamp = image.stat().st_mtime_ns

        code, _, err = run_main(capsys, "flash", "--port", port, "--model", str(P1P2P5.parent), "--env", "uno")
        assert code == 2 and "--env uno: a virtual rig's board is built for its backend" in err
        with socket.create_connection(("127.0.0.1", int(port.rsplit(":", 1)[1]))):  # another client holds the port
            time.sleep(0.3)
            code, _, err = run_main(capsys, "flash", "--port", port, "--model", str(P1P2P5.parent))
        assert code == 2 and "cannot reach the virtual rig's board before flashing it" in err
        assert err.count("\n") == 1 and image.stat().st_mtime_ns == stamp, "nothing was built or installed"

        done = host("flash", "--port", port, "--model", str(P1P2P5.parent))
        assert done.returncode == 0, done.stderr
        want, was = stated_hash(P1P2P5.read_text()), stated_hash(HEADER.read_text())
        assert f"the board reports weights hash 0x{want:08X} (was 0x{was:08X})" in done.stdout
        code, out, err = run_main(capsys, "info", "--port", port, "--json")
        assert code == 0 and json.loads(out)["weights_hash"] == f"0x{want:08X}", err
        assert json.loads(out)["readout_sensors"] == [1, 2, 5]
    assert proc.returncode == 0
    assert not (REPO / "build" / "sim" / "rigs" / f"{port.rsplit(':', 1)[1]}.json").exists(), "host sim cleaned up"
    assert not image.parent.exists()
    assert HEADER.read_bytes() == header_before, "the checked-in header is not touched"
    assert (REPO / "build" / "sim" / "libboard_native.so").read_bytes() == board_before, "nor the default board"
    code, _, err = run_main(capsys, "flash", "--port", port, "--model", str(P1P2P5.parent))
    assert code == 2 and "no virtual rig of this checkout serves that port" in err


def test_a_virtual_rig_that_is_gone(tmp_path: Path, capsys) -> None:
    rigs_dir = REPO / "build" / "sim" / "rigs"
    rigs_dir.mkdir(parents=True, exist_ok=True)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    entry = rigs_dir / f"{port}.json"
    entry.write_text(
        json.dumps(
            {
                "url": f"socket://127.0.0.1:{port}",
                "pid": int(dead.stdout),
                "backend": "native",
                "command": ["x"],
                "images": [str(tmp_path / "x")],
            }
        )
    )
    try:
        code, _, err = run_main(capsys, "flash", "--port", f"socket://127.0.0.1:{port}", "--model", str(ALL5))
    finally:
        entry.unlink(missing_ok=True)
    assert code == 2 and f"the virtual rig that served it (host sim, pid {int(dead.stdout)}) is gone" in err
