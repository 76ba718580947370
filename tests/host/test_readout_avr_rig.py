"""The Mega image under simavr streams exactly the θ̂ the host's emulation computes, frame by frame.

The board runs the repository's default header (trained on shared/fixtures/); the AVR readout is
the assembly kernel with its weights in program memory. The host parses the same header
(pneumarc.train.parse_header) and emulates the integer readout (shared/readout_format.md §3) on
the counts the firmware streamed. Every frame since the board's reset must agree to the last bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pneumarc import wire
from pneumarc.train import emulate
from pneumarc.train.header import parse_header
from sim_helpers import circular_trial, run_trial

HEADER = Path(__file__).resolve().parents[2] / "firmware" / "include" / "readout_weights.h"
TICK_US = 10_000


def test_avr_theta_equals_the_host_emulation_frame_by_frame(avr: list[str]) -> None:
    parsed = parse_header(HEADER.read_text(), str(HEADER))
    trial = run_trial(avr, "avr", circular_trial(0.5, 12.5), topology="sealed", p0_psi=2.0, seed=11, limit_s=120.0)
    info = trial.info.fields
    assert info["weights_hash"] == parsed.model.hash and info["board"] == wire.Board.megaatmega2560
    tel = trial.telemetry
    assert np.all(np.diff([f.time_us for f in tel]) == TICK_US), "one frame per tick since the reset"
    assert len(tel) >= 1200
    counts = np.array([f.fields["adc_counts"] for f in tel])
    streamed = np.array([f.fields["theta_mdeg"] for f in tel])
    want = emulate(parsed.model, counts)
    bad = np.flatnonzero(streamed != want.theta_mdeg)
    assert bad.size == 0, f"{bad.size} of {len(tel)} frames differ, the first at tick {bad[0] + 1}"
    assert len(np.unique(streamed)) > 200, "θ̂ moved: the comparison is not of a constant"
