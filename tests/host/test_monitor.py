"""``host monitor`` against the virtual rig: the live view shows what the rig does, then stops it."""

from __future__ import annotations

import re
import subprocess
import sys

from record_helpers import running_rig


def test_monitor_shows_pressures_and_both_angles_and_stops_the_rig(native) -> None:
    with running_rig(speed=2.0) as run:
        proc = subprocess.run(
            [sys.executable, "-m", "pneumarc.cli", "monitor", "--port", run.port, "--mocap", run.mocap,
             "--waveform", "circular", "--pmax", "10", "--duration", "4", "--no-plot"],
            capture_output=True, text=True, timeout=60)
        steps = [r for _, r in run.steps()]
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("t ")]
    assert len(lines) > 20  # about ten a second, one line each when stdout is not a terminal
    last = lines[-1]
    assert re.search(r"frames/s", last) and all(f"P{i} " in last for i in range(1, 6))
    theta = [float(m) for m in re.findall(r"θ\s+(-?\d+\.\d+)°", "\n".join(lines))]
    assert theta and max(theta) > 0.5  # the arm bends under the waveform and mocap sees it
    psi = [float(v) for v in re.findall(r"P1\s+(-?\d+\.\d+)", "\n".join(lines))]
    assert max(psi) - min(psi) > 0.01  # the sensing pouch responds
    assert "frames" in proc.stderr
    assert steps[-1].dac_codes == (0, 0, 0)  # the monitor stopped the outputs on its way out
