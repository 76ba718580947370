"""The firmware's watchdog and ``host record`` on an unpaced virtual rig (10x real time and more):
a recorder held up, by its disk or by the machine, stays alive as it would on the bench, and
one stopped longer than the bench's watchdog allows is stopped by it.

The stalls are real: the recorder's process is stopped with SIGSTOP (the machine did not run it)
or its trial file's flush sleeps (a disk that takes its time); the rig runs the real firmware,
whose 1 s host watchdog (firmware_config.h) is what ends a trial.
"""

from __future__ import annotations

import json
import signal
import time

import pytest

from record_helpers import host_record, running_rig

pytestmark = pytest.mark.usefixtures("native")

WATCHDOG_S = 1.0  # firmware_config.h: the host watchdog


def rows(out) -> int:
    csv = out.with_suffix(".csv")
    return len(csv.read_text().splitlines()) if csv.exists() else 0


def test_a_recorder_whose_disk_stalls_keeps_the_firmware_alive(tmp_path, monkeypatch) -> None:
    from pneumarc import trial
    from pneumarc.record.session import TrialSpec, record_trial

    flush = trial.TrialWriter.flush
    stalls = {"left": 1}

    def slow_flush(self) -> None:  # an fsync on a disk that hangs for 1.5 s, longer than the watchdog
        flush(self)
        if stalls["left"] and self.meta["counts"].get("rows", 0) > 100:
            stalls["left"] -= 1
            time.sleep(1.5)

    monkeypatch.setattr(trial.TrialWriter, "flush", slow_flush)
    with running_rig(mocap=False, speed=None) as run:
        result = record_trial(run.port, tmp_path / "t", TrialSpec(duration_s=6.0))
    meta = json.loads(result.path.with_suffix(".json").read_text())
    assert stalls["left"] == 0, "the stalls happened"
    assert result.complete, result.stop_reason
    assert meta["counts"]["host_timeouts"] == 0
    assert meta["keep_alive"]["main_loop_longest_s"] >= 1.5 and meta["keep_alive"]["flush_longest_s"] >= 1.5


def test_a_recorder_the_machine_stops_briefly_is_timed_by_the_wall_clock(tmp_path) -> None:
    out = tmp_path / "t"
    with running_rig(mocap=False, speed=None) as run:
        proc = host_record(out, run.port, "--duration", "8")
        deadline = time.monotonic() + 60
        while rows(out) < 150:
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.02)
        sim0, wall0 = run.rig.sim_us, time.monotonic()
        for _ in range(3):  # the whole recorder not scheduled for 0.2 s: at 10x, 2 s of device time
            proc.send_signal(signal.SIGSTOP)
            time.sleep(0.2)
            proc.send_signal(signal.SIGCONT)
            time.sleep(0.3)
        speed = (run.rig.sim_us - sim0) / 1e6 / (time.monotonic() - wall0)
        stdout, stderr = proc.communicate(timeout=60)
        silent_steps = run.rig.stats.host_silent_steps
    assert proc.returncode == 0, stdout + stderr
    if speed > 4.0:  # then 0.2 s of silence would have been 0.8 s of device time or more, at the rig's pace
        assert silent_steps > 0, "the rig ran at real time while the host was silent"


def test_a_recorder_stopped_longer_than_the_watchdog_is_stopped_by_it(tmp_path) -> None:
    out = tmp_path / "t"
    with running_rig(mocap=False, speed=None) as run:
        proc = host_record(out, run.port, "--duration", "8")
        deadline = time.monotonic() + 60
        while rows(out) < 150:
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.02)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(WATCHDOG_S + 0.7)  # as on the bench: a second of silence trips it
        proc.send_signal(signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert stdout.strip().endswith("; INCOMPLETE")
    assert "the firmware's watchdog stopped the rig: the host fell silent for longer than 1000 ms" in stderr
