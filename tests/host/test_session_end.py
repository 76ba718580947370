"""Every host command sends ``stop`` before it closes the board's port, however it ends.

On a pseudo-terminal board (``pty_board``: the reference codec reads what the host sent) the
last frame of every command is ``stop``; on the virtual rig, the DAC codes the board's MCP4725
models hold go to 0 within a few ticks of a session's end, long before the firmware's host
watchdog (``host_timeout_ms`` of the info frame, 1 s) would have zeroed them.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flash_helpers import HEADER, REPO, TEST_WEIGHTS, fake_platformio, host, stated_hash
from pneumarc.cli import main
from pneumarc.device import connect
from pty_board import PtyBoard
from record_helpers import running_rig

ALL5 = TEST_WEIGHTS / "all5" / "readout_weights.h"
# A few ticks (10 ms each) for the stop to cross the link and the next tick to write the DACs,
# far below the firmware's 1 s host watchdog, which is what zeroes them when no stop comes.
STOP_WITHIN_US = 200_000


@pytest.fixture
def board(reference):
    b = PtyBoard(reference, weights_hash=stated_hash(ALL5.read_text())).start()
    yield b
    b.close()


def _project(tmp_path: Path) -> Path:
    folder = tmp_path / "project"
    (folder / "firmware" / "include").mkdir(parents=True)
    shutil.copy(REPO / "platformio.ini", folder / "platformio.ini")
    shutil.copy(HEADER, folder / "firmware" / "include" / "readout_weights.h")
    return folder


@pytest.mark.parametrize(
    "argv",
    [
        ["info"],
        ["info", "--json"],
        ["monitor", "--duration", "0.3", "--no-plot"],
        ["monitor", "--waveform", "circular", "--duration", "0.3", "--no-plot"],
        ["flash", "--model", str(ALL5)],
    ],
    ids=["info", "info-json", "monitor", "monitor-waveform", "flash-hash-check"],
)
def test_every_command_sends_stop_last(argv: list[str], board: PtyBoard, tmp_path: Path, capsys, monkeypatch) -> None:
    """info and flash run host's main() in this process (a subprocess adds seconds of imports);
    monitor a subprocess (its terminal view writes to the sys.stdout of its import)."""
    if argv[0] == "monitor":
        done = host(*argv, "--port", board.path, timeout=60)
        assert done.returncode == 0, done.stderr
    else:
        if argv[0] == "flash":
            env, _ = fake_platformio(tmp_path)
            for key in ("PNEUMARC_PIO", "FAKE_PIO_LOG"):
                monkeypatch.setenv(key, env[key])
            argv = [*argv, "--project", str(_project(tmp_path))]
        code = main([*argv, "--port", board.path])
        assert code == 0, capsys.readouterr().err
    time.sleep(0.1)  # the board's thread reads what is left in the pty
    assert board.received and board.received[-1] == "stop", board.received


def test_a_session_ended_by_ctrl_c_or_an_error_sends_stop(board: PtyBoard) -> None:
    for ending in (KeyboardInterrupt, RuntimeError):
        before = len(board.received)
        with pytest.raises(ending), connect(board.path) as device:
            device.command("set_pressures", pressure_mpsi=(1000, 0, 0), duration_ms=0)
            raise ending()
        time.sleep(0.1)
        assert board.received[before:][-2:] == ["set_pressures", "stop"], board.received


def test_a_stop_already_acknowledged_is_not_sent_again(board: PtyBoard) -> None:
    with connect(board.path) as device:
        device.command("start_waveform", waveform="circular", pmax_mpsi=1000, duration_ms=0, period_ms=10000)
        assert device.stop_outputs()
        device.send("ping")  # leaves the outputs as they are
    time.sleep(0.1)
    assert board.received[-3:] == ["start_waveform", "stop", "ping"], board.received


def _driven(record) -> bool:
    """The DACs hold written codes (0xFFFF: not written since reset), not all 0."""
    return max(record.dac_codes) <= 4095 and any(record.dac_codes)


def _now_us(run) -> int:
    """The rig's simulated time (µs; unlike device time, it does not start over at a reset)."""
    return run.steps()[-1][1].sim_us


def _zero_after(run, sim_us: int) -> int | None:
    """Simulated time (µs) of the first step after ``sim_us`` that ended with all DACs at 0."""
    return next((r.sim_us for _, r in run.steps() if r.sim_us > sim_us and r.dac_codes == (0, 0, 0)), None)


def test_on_the_virtual_rig_an_exception_leaves_the_dacs_at_zero(native) -> None:
    with running_rig(mocap=False) as run:
        last_us = 0
        with pytest.raises(RuntimeError), connect(run.port) as device:
            device.command("set_pressures", pressure_mpsi=(3000, 2000, 1000), duration_ms=0)
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                tele = [f for _, f in device.poll(0.1) if f.type == "telemetry"]
                if tele and all(tele[-1].fields["dac_code"]):
                    last_us = _now_us(run)
                    break
            assert last_us, "the DACs never took the commanded pressures"
            raise RuntimeError("a bug in a host command")
        time.sleep(0.5)
        zero = _zero_after(run, last_us)
    assert zero is not None and zero - last_us <= STOP_WITHIN_US, (last_us, zero)


def test_on_the_virtual_rig_ctrl_c_of_host_monitor_leaves_the_dacs_at_zero(native) -> None:
    with running_rig(mocap=False) as run:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "pneumarc.cli",
                "monitor",
                "--port",
                run.port,
                "--waveform",
                "circular",
                "--pmax",
                "8",
                "--no-plot",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not any(_driven(r) for _, r in run.steps()[-5:]):
                time.sleep(0.1)
            time.sleep(0.2)
            proc.send_signal(signal.SIGINT)
            interrupted_us = _now_us(run)
            proc.wait(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
        time.sleep(0.5)
        assert _driven(next(r for _, r in reversed(run.steps()) if r.sim_us <= interrupted_us)), "the waveform ran"
        zero = _zero_after(run, interrupted_us)
    assert zero is not None and zero - interrupted_us <= STOP_WITHIN_US, (interrupted_us, zero, proc.stderr.read())
