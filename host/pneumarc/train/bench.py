"""``host train --bench``: how long the whole training takes on the paper's study size (:func:`bench`)."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pneumarc.train.header import generate_header
from pneumarc.train.pipeline import train
from pneumarc.train.synthetic import synthetic_trial, write_trial
from pneumarc.trial import read_trial


@dataclass
class BenchResult:
    trials: int
    seconds_per_trial: float
    ticks: int
    train_s: float  # train(): samples, fit, scores, quantisation, fixed-point scores
    header_s: float
    stages: dict[str, float] = field(default_factory=dict)
    read_one_s: float | None = None  # read_trial of one written trial of the same length
    warm_s: float | None = None  # the fastest repeat of train() in the same process

    @property
    def total_s(self) -> float:
        return self.train_s + self.header_s


def bench(
    trials: int = 36,
    seconds: float = 200.0,
    rng: int | np.random.Generator | None = 0,
    read_file: bool = True,
    repeat: int = 2,
    log: Callable[[str], None] = print,
) -> BenchResult:
    """Times training on ``trials`` synthetic trials of ``seconds`` each; prints as it goes.

    The training runs ``repeat`` times: the first pays for memory the process has not touched yet
    (in a virtual machine that is most of it), the later ones show the steady-state cost. The
    result holds the first (cold) run, ``warm_s`` the fastest of the others.

    The study is 36 trials of 200 s at 100 Hz (720,000 ticks). This makes that many
    synthetic trials (``pneumarc.train.synthetic``; making them is not timed), trains the paper's
    model on all of them at once (5 pouches x 20 lags: read, samples, fit, scores, quantisation and
    the fixed-point scores), generates the header, and prints the time of each stage. Reading trial
    files is timed apart, on one trial written to a temporary folder and read back with
    ``pneumarc.trial.read_trial``, and scaled to the study, since the trials are made in memory.
    """
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    log(f"making {trials} synthetic trials of {seconds:g} s (not timed) ...")
    ps = [(1.0, 5.0), (2.0, 5.0), (3.0, 5.0), (1.0, 10.0), (2.0, 10.0), (3.0, 10.0)]  # the study's P0 x p_max
    data = [
        synthetic_trial(f"synthetic_{i:02d}", seconds, g, p0_psi=ps[i % 6][0], pmax_psi=ps[i % 6][1])
        for i in range(trials)
    ]
    ticks = sum(len(t) for t in data)
    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    readout = train(data, timings=stages)
    t1 = time.perf_counter()
    generate_header(readout)
    t2 = time.perf_counter()
    result = BenchResult(trials, seconds, ticks, t1 - t0, t2 - t1, stages)
    m = readout.metrics
    log(
        f"trained 5 pouches x 20 lags on {trials} trials ({ticks:,} ticks, {m['samples_train']:,} train and "
        f"{m['samples_test']:,} test samples): {result.train_s:.2f} s; header {result.header_s:.3f} s; "
        f"total {result.total_s:.2f} s"
    )
    log("  " + ", ".join(f"{k} {v:.2f} s" for k, v in stages.items()))
    warm = []
    for _ in range(max(0, repeat - 1)):
        t3 = time.perf_counter()
        train(data)
        warm.append(time.perf_counter() - t3)
    if warm:
        result.warm_s = min(warm)
        log(f"  again in the same process: {', '.join(f'{w:.2f} s' for w in warm)} (memory already touched)")
    log(
        f"  test NMSE {m['nmse_test_float']:.6g} float, {m['nmse_test_fixed']:.6g} fixed; "
        f"max |dtheta| {m['max_abs_delta_deg']:.5f} deg (synthetic data: timing only)"
    )
    if read_file:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "one"
            write_trial(path, data[0])
            t4 = time.perf_counter()
            read_trial(path)
            result.read_one_s = time.perf_counter() - t4
        log(
            f"  reading trial files (pneumarc.trial.read_trial): {result.read_one_s:.2f} s for one trial of "
            f"{seconds:g} s, so about {trials * result.read_one_s:.1f} s for {trials}"
        )
    return result
