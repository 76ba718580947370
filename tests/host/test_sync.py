"""Clock fits on receive times (pneumarc.record.sync) against streams whose clocks are known.

Each stream is made here: events on a source clock that maps to the host clock by a chosen
offset and rate (the drift of a resonator: up to 0.5 %), arriving with a latency that is never
below a floor and is mostly a little above it, with bursts of late arrivals (a host that was
busy). The fit must put the line within a fraction of a tick of the truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from pneumarc.record.sync import Aligner, EnvelopeFit

TICK_S = 0.01


def arrivals(rng: np.random.Generator, src: np.ndarray, a: float, b: float, floor_s: float) -> np.ndarray:
    """Host receive times: a + b * src + floor + exponential jitter, 5 % of arrivals 20-80 ms late."""
    lat = floor_s + rng.exponential(0.0015, src.size)
    late = rng.random(src.size) < 0.05
    lat[late] += rng.uniform(0.02, 0.08, late.sum())
    return a + b * src + lat


@pytest.mark.parametrize("rate", [1.0, 1.005, 0.995, 0.25])  # 0.25: a virtual rig at 4x real time
def test_envelope_recovers_offset_and_rate(rate: float) -> None:
    rng = np.random.default_rng(1)
    src = np.arange(0, 60, TICK_S)
    rx = arrivals(rng, src, 1234.5, rate, 0.003)
    fit = EnvelopeFit()
    for s, r in zip(src, rx, strict=True):
        fit.add(s, r)
    line = fit.line()
    assert line is not None
    recent = src[-200:]  # the recorder aligns each tick within a second of the newest data
    truth = 1234.5 + 0.003 + rate * recent  # the floor stays in the offset
    err = np.abs(line.to_host(recent) - truth)
    assert err.max() < 0.001, err.max()


def test_no_line_before_three_buckets() -> None:
    fit = EnvelopeFit(bucket_s=0.1)
    for s in np.arange(0, 0.2, TICK_S):
        fit.add(s, s + 5.0)
    assert fit.line() is None
    for s in np.arange(0.2, 0.45, TICK_S):
        fit.add(s, s + 5.0)
    assert fit.line() is not None


@pytest.mark.parametrize("rate", [1.0, 0.5])
@pytest.mark.parametrize("mocap_latency_s", [0.0, 0.03])
def test_aligner_maps_device_ticks_onto_the_mocap_clock(rate: float, mocap_latency_s: float) -> None:
    """Device clock d, mocap clock m = d + 1000.37 (the truth); both reach the host at ``rate``
    host seconds per source second. Telemetry of the tick at d leaves at d + 10 ms; a mocap frame
    exposed at m is transmitted ``mocap_latency_s`` later with that transmit stamp."""
    rng = np.random.default_rng(7)
    offset = 1000.37
    dev = np.arange(0, 30, TICK_S)
    dev_rx = arrivals(rng, dev + 0.010, 50.0, rate, 0.0005)
    exposure = np.arange(0, 30, 1 / 120) + offset
    transmit = exposure + mocap_latency_s
    moc_rx = arrivals(rng, transmit - offset, 50.0, rate, 0.0002)
    al = Aligner()
    events = sorted(
        [(r, "d", s) for r, s in zip(dev_rx, dev, strict=True)]
        + [(r, "m", s) for r, s in zip(moc_rx, transmit, strict=True)]
    )
    for r, kind, s in events:
        if kind == "d":
            al.add_telemetry(s, r)
        else:
            al.add_mocap(s, r)
    got = np.asarray(al.mocap_time_of(dev[-100:]))
    err = np.abs(got - (dev[-100:] + offset))
    assert err.max() < TICK_S, err.max()
    assert err.max() < 0.002  # in practice: the difference of the two latency floors


@pytest.mark.parametrize("jump_s", [0.2, 0.02])
def test_a_step_in_the_relation_starts_a_new_fit(jump_s: float) -> None:
    """A virtual rig that stalls, or falls behind its pace and takes it up again: every arrival
    from then on is later. Within half a second the fit describes the new relation."""
    rng = np.random.default_rng(3)
    src = np.arange(0, 20, TICK_S)
    rx = arrivals(rng, src, 10.0, 0.5, 0.001)
    rx[src >= 12] += jump_s
    fit = EnvelopeFit()
    for s, r in zip(src[src < 12.5], rx[src < 12.5], strict=True):
        fit.add(s, r)
    line = fit.line()
    recent = src[(src >= 12.3) & (src < 12.5)]
    err = np.abs(line.to_host(recent) - (10.0 + 0.001 + jump_s + 0.5 * recent))
    assert err.max() < 0.002 and fit.restarts >= 1
