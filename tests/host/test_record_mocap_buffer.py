"""The recorder's mocap buffer: samples on the mocap clock, interpolated onto a tick's time."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pytest

from pneumarc.record.session import _MocapBuffer


class Body(NamedTuple):
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w
    tracked: bool = True


def about_x(deg: float) -> tuple[float, float, float, float]:
    h = math.radians(deg) / 2
    return (math.sin(h), 0.0, 0.0, math.cos(h))


def buffer_with(samples: list[tuple[float, float, bool]], max_gap_s: float = 0.1) -> _MocapBuffer:
    """Bodies 1 (fixed, identity) and 3 (tilted by ``deg`` about x, at x = ``deg`` mm)."""
    buf = _MocapBuffer((1, 3), ref=1, tip=3, max_gap_s=max_gap_s)
    for t, deg, tracked in samples:
        buf.add(
            t, {1: Body((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)), 3: Body((deg / 1000, 0.0, 0.0), about_x(deg), tracked)}
        )
    return buf


def test_an_exact_hit_is_that_sample() -> None:
    buf = buffer_with([(1.00, 10.0, True), (1.01, 20.0, True)])
    row = buf.at(1.01)
    assert row[0] == pytest.approx(20.0)  # Eq. 3: the angle between the two bodies
    assert row[8] == pytest.approx(0.020)  # body 3's x


def test_between_two_samples_is_linear_and_the_quaternion_stays_unit() -> None:
    buf = buffer_with([(1.00, 10.0, True), (1.01, 20.0, True), (1.02, 30.0, True)])
    row = buf.at(1.0125)  # a quarter of the way from 20 to 30 degrees
    assert row[0] == pytest.approx(22.5)
    assert row[8] == pytest.approx(0.0225)
    q = row[11:15]
    assert np.linalg.norm(q) == pytest.approx(1.0)
    # Normalised lerp of 20 and 30 degrees about x, a quarter of the way: close to 22.5 degrees.
    assert 2 * math.degrees(math.atan2(q[0], q[3])) == pytest.approx(22.5, abs=0.01)


def test_outside_the_samples_a_wide_gap_or_an_untracked_body_is_none() -> None:
    buf = buffer_with([(1.00, 10.0, True), (1.30, 20.0, True), (1.31, 25.0, False), (1.32, 30.0, True)])
    assert buf.at(0.99) is None and buf.at(1.33) is None
    assert buf.at(1.10) is None, "0.3 s between the samples: more than max_gap_s"
    assert buf.at(1.305) is None and buf.at(1.31) is None, "body 3 untracked at 1.31 s"
    assert buf.at(1.30)[0] == pytest.approx(20.0)
