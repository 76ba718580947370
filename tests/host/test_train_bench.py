"""The training benchmark: 36 trials of 200 s, the paper's study size (``host train --bench``).

Prints the time of every stage to the terminal (pytest's capture is bypassed for it); it asserts
what was trained, never how long it took.
"""

from __future__ import annotations

import contextlib
import io

from pneumarc.cli import main
from pneumarc.train.bench import bench


def test_bench_prints_the_time_of_36_trials_of_200_s(capsys) -> None:
    lines: list[str] = []
    with capsys.disabled():
        print()
        result = bench(36, 200.0, rng=0, log=lambda line: (print(line), lines.append(line)))
    assert result.trials == 36 and result.ticks == 36 * 20_000
    assert result.train_s > 0 and result.warm_s is not None and result.read_one_s is not None
    assert set(result.stages) == {"read", "samples", "fit", "score", "quantise"}
    assert any(line.startswith("trained 5 pouches x 20 lags on 36 trials (720,000 ticks") for line in lines)


def test_bench_option_of_the_cli() -> None:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["train", "--bench", "2"]) == 0
    assert "trained 5 pouches x 20 lags on 2 trials (40,000 ticks" in out.getvalue()
