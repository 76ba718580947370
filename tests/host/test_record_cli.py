"""``host record`` as a user runs it: the duration checked before the port opens, a busy port,
what goes to stdout and stderr, and the exit code that says complete, incomplete or failed.

Expected limits come from shared/wire_format.json (start_waveform's duration_ms is a u32 of
milliseconds) and the firmware's 100 Hz tick (firmware_config.h), written out here.
"""

from __future__ import annotations

import io
import json
import signal
import socket
import time

import pytest

from pneumarc.cli import main
from record_helpers import host_record, running_rig

U32_MAX = 2**32 - 1
TICK_MS = 10  # 100 Hz
LARGEST_MS = U32_MAX // TICK_MS * TICK_MS  # the largest whole number of ticks a u32 of ms holds


class Listener:
    """A TCP port that records whether anyone connected (opening a port resets an Arduino)."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.url = f"socket://127.0.0.1:{self.sock.getsockname()[1]}"

    def connected(self) -> bool:
        self.sock.settimeout(0.2)
        try:
            conn, _ = self.sock.accept()
        except TimeoutError:
            return False
        conn.close()
        return True

    def close(self) -> None:
        self.sock.close()


@pytest.mark.parametrize(
    ("duration", "message"),
    [
        ("0.004", "--duration 0.004 s is shorter than one tick of the firmware (10 ms at 100 Hz)"),
        ("0.0099", "--duration 0.0099 s is shorter than one tick of the firmware (10 ms at 100 Hz)"),
        (f"{(LARGEST_MS + 10) / 1000}", f"is more than the firmware takes: at most {LARGEST_MS / 1000:.10g} s"),
        ("1e12", f"u32 of milliseconds, {LARGEST_MS} at 100 Hz"),
    ],
)
def test_a_duration_the_firmware_refuses_is_refused_before_the_port_opens(
    capsys, tmp_path, duration: str, message: str
) -> None:
    keep = tmp_path / "keep.txt"
    keep.write_text("untouched\n")
    port = Listener()
    try:
        code = main(
            ["record", "--port", port.url, "--duration", duration, "--out", str(tmp_path / "t"), "--no-progress"]
        )
        err = capsys.readouterr().err
        assert code == 2, err
        assert err.startswith("host record: error: ") and err.count("\n") == 1 and message in err, err
        assert not port.connected(), "the port was opened (which resets the board)"
    finally:
        port.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"] and keep.read_text() == "untouched\n"


@pytest.mark.parametrize(
    ("seconds", "tick_hz", "ms"),
    [
        (200.0, 100, 200_000),
        (3.344, 100, 3340),
        (3.346, 100, 3350),
        (0.01, 100, 10),
        (LARGEST_MS / 1000, 100, LARGEST_MS),
        (1.0, 128, 1000),
        (0.01, 128, 125),  # 128 Hz: whole ms in whole ticks come in 125 ms = 16 ticks
    ],
)
def test_durations_become_whole_ticks_of_u32_milliseconds(seconds: float, tick_hz: int, ms: int) -> None:
    from pneumarc.record.session import firmware_duration_ms

    assert firmware_duration_ms(seconds, tick_hz) == ms


def test_help_documents_the_exit_codes(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["record", "--help"])
    out = capsys.readouterr().out
    assert "exit codes:" in out and "0  complete" in out and "1  incomplete" in out and "2  failed" in out


pytestmark_rig = pytest.mark.usefixtures("native")


@pytestmark_rig
def test_a_rounded_duration_is_stated_and_recorded(tmp_path, capsys) -> None:
    out = tmp_path / "t"
    with running_rig(mocap=False, speed=None) as run:  # in this process; two tests below run the subprocess
        code = main(["record", "--port", run.port, "--out", str(out), "--no-progress", "--duration", "1.004"])
        stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    assert "--duration 1.004 s is not a whole number of the firmware's 10 ms ticks: recording 1 s" in stdout
    trial = json.loads(out.with_suffix(".json").read_text())["trial"]
    assert trial["duration_s"] == 1.0 and trial["duration_requested_s"] == 1.004
    assert stdout.strip().splitlines()[-1].endswith("; complete") and "host record" not in stderr


@pytestmark_rig
def test_an_interrupted_trial_exits_1_with_its_reason_on_stderr(tmp_path) -> None:
    out = tmp_path / "t"
    with running_rig(mocap=False) as run:
        proc = host_record(out, run.port, "--duration", "30")
        deadline = time.monotonic() + 60
        while not (out.with_suffix(".csv").exists() and len(out.with_suffix(".csv").read_text().splitlines()) > 50):
            assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert stdout.strip().endswith("; INCOMPLETE") and "Ctrl-C" not in stdout
    assert stderr.strip().splitlines()[-1] == "host record: incomplete: interrupted (Ctrl-C)"
    assert json.loads(out.with_suffix(".json").read_text())["complete"] is False


@pytestmark_rig
@pytest.mark.parametrize("command", ["record", "info"])
def test_a_second_client_on_a_virtual_rig_gets_port_busy(capsys, tmp_path, command: str) -> None:
    with running_rig(mocap=False) as run:
        host, port = run.rig.serial.host, run.rig.serial.port
        holder = socket.create_connection((host, port), timeout=5)  # another program has the port
        try:
            deadline = time.monotonic() + 5
            while not run.rig.serial.connected:
                assert time.monotonic() < deadline
                time.sleep(0.01)
            argv = [command, "--port", run.port] + (
                ["--out", str(tmp_path / "t"), "--no-progress"] if command == "record" else []
            )
            code = main(argv)
        finally:
            holder.close()
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith(f"host {command}: error: ") and err.count("\n") == 1 and "port busy" in err, err
    assert list(tmp_path.iterdir()) == []


class BadDatagramsSource:
    """A mocap source that delivers nothing and has counted bad datagrams (the NatNet client's contract)."""

    bad_datagrams = 3
    last_bad_datagram = "frame of data: 8 bytes, a rigid-body count of 1000 needs more"

    def drain(self) -> list:
        return []

    def close(self) -> None:
        pass


@pytestmark_rig
def test_bad_mocap_datagrams_are_in_the_metadata_and_the_progress_line(tmp_path) -> None:
    from pneumarc.record.cli import ProgressLine
    from pneumarc.record.session import TrialSpec, record_trial

    shown = io.StringIO()
    with running_rig(mocap=False, speed=None) as run:
        result = record_trial(
            run.port,
            tmp_path / "t",
            TrialSpec(duration_s=1.0),
            mocap=BadDatagramsSource(),
            mocap_url="natnet://test",
            hold_s=0.0,
            progress=ProgressLine(shown),
        )
    meta = json.loads(result.path.with_suffix(".json").read_text())
    assert meta["mocap"]["bad_datagrams"] == 3
    assert meta["mocap"]["last_bad_datagram"] == BadDatagramsSource.last_bad_datagram
    assert "bad mocap datagrams 3" in shown.getvalue()


@pytestmark_rig
def test_a_start_the_firmware_refuses_fails_and_leaves_no_trial(capsys, tmp_path) -> None:
    with running_rig(mocap=False) as run:
        run.rig.nack(0x60)  # a DAC that does not answer: the firmware refuses to drive the outputs
        time.sleep(0.3)
        code = main(["record", "--port", run.port, "--duration", "2", "--out", str(tmp_path / "t"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("host record: error: nothing recorded: the firmware refused start_waveform: output_fault")
    assert err.count("\n") == 1 and list(tmp_path.iterdir()) == []


@pytestmark_rig
def test_progress_and_summary_go_to_stdout_and_a_complete_trial_leaves_stderr_empty(tmp_path) -> None:
    import subprocess
    import sys

    with running_rig(mocap=False, speed=None) as run:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "pneumarc.cli",
                "record",
                "--port",
                run.port,
                "--out",
                str(tmp_path / "t"),
                "--duration",
                "1",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    # Nothing but the nominal-calibration warning, when the rig's EEPROM has no valid record.
    warnings = [line for line in proc.stderr.splitlines() if line.startswith("WARNING: calibration: board record ")]
    assert proc.returncode == 0 and len(warnings) <= 1, proc.stderr
    assert proc.stderr == "".join(w + "\n" for w in warnings), proc.stderr
    assert "frames/s" in proc.stdout and proc.stdout.rstrip().endswith("; complete")
