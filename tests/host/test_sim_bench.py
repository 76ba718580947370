"""`host sim --bench`: its arithmetic against the virtual rig's targets, and one short real run."""

from __future__ import annotations

import pytest

from pneumarc.sim.bench import BenchResult, bench, target_verdict


def _result(backend: str, wall_s: float, twin_alone_s: float, sim_s: float = 10.0) -> BenchResult:
    return BenchResult(
        backend, sim_s, wall_s, 1000, twin_s=0.8 * wall_s, board_s=0.1 * wall_s, twin_alone_s=twin_alone_s
    )


@pytest.mark.parametrize(
    ("wall_s", "verdict"),
    [
        (1.19, "native adds at most 20% (+19%): met"),
        (1.25, "native adds at most 20% (+25%): NOT met"),
        (1.05, "native adds at most 20% (+5%): met"),
    ],
)
def test_the_native_target_is_what_the_rig_adds_to_the_twin_alone(wall_s: float, verdict: str) -> None:
    assert target_verdict(_result("native", wall_s, twin_alone_s=1.0)) == verdict


@pytest.mark.parametrize(
    ("wall_s", "verdict"),
    [
        (3.0, "avr at least 3x real time (3.3x): met"),
        (4.0, "avr at least 3x real time (2.5x): NOT met"),
    ],
)
def test_the_avr_target_is_a_multiple_of_real_time(wall_s: float, verdict: str) -> None:
    assert target_verdict(_result("avr", wall_s, twin_alone_s=1.0)) == verdict


def test_a_short_native_bench_counts_every_step(native: list[str]) -> None:
    result = bench("native", 1.0)
    assert result.steps == 100 and result.sim_s == pytest.approx(1.0)
    assert 0 < result.twin_s < result.wall_s and 0 < result.board_s < result.wall_s
    assert result.twin_alone_s > 0
    assert "per step: twin" in result.line()
