"""``host train --search``: sensor subsets x lag counts, test NMSE beside the on-chip cost (:func:`search`;
the cycle measurements: ``shared/readout_format.md`` §7).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.train.dataset import resolve_trials
from pneumarc.train.pipeline import check_lags, train
from pneumarc.trial import Trial

# (m, L) -> (push, estimate) cycles on the atmega2560, shift 16: build/simavr/bench_atmega2560.log
# as `bash tools/simavr/bench.sh` prints it (cases 5x20, 3x20, 1x20, 5x10).
MEASURED_CYCLES: dict[tuple[int, int], tuple[int, int]] = {
    (5, 20): (523, 3951),
    (3, 20): (363, 2565),
    (1, 20): (204, 1179),
    (5, 10): (521, 2261),
}
TICK_CYCLES = 160_000  # 10 ms at 16 MHz
MODEL_BYTES = 18  # bias 8, shift 1, lags 1, count 1, three 2-byte pointers, padding (ReadoutModel)
DEFAULT_LAGS = (5, 10, 20, 30, 40)


def _fit_cycles() -> tuple[float, float, float]:
    rows = [(1.0, m * lags, m) for (m, lags) in MEASURED_CYCLES]
    total = [sum(MEASURED_CYCLES[k]) for k in MEASURED_CYCLES]
    coef, *_ = np.linalg.lstsq(np.array(rows), np.array(total, dtype=float), rcond=None)
    return float(coef[0]), float(coef[1]), float(coef[2])


CYCLE_MODEL = _fit_cycles()
"""(a, b, c) of cycles = a + b·m·L + c·m, push + estimate per tick, fitted to MEASURED_CYCLES."""


def readout_cycles(m: int, lags: int) -> int:
    """Cycles of the readout per tick (push + estimate) for m sensors x L lags, from CYCLE_MODEL."""
    a, b, c = CYCLE_MODEL
    return int(round(a + b * m * lags + c * m))


def flash_bytes(m: int, lags: int) -> int:
    """The model's data in flash: the weight table (2·m·L) + sensors and centres (3·m) + the rest."""
    return 2 * m * lags + 3 * m + MODEL_BYTES


def ram_bytes(m: int, lags: int) -> int:
    """The readout's RAM: the 5 x 2L int16 history + sensors and centres."""
    return 20 * lags + 3 * m


@dataclass(frozen=True)
class Candidate:
    """One configuration's scores and costs."""

    sensors: tuple[int, ...]
    lags: int
    nmse_test_float: float
    nmse_test_fixed: float | None
    cycles: int
    flash_bytes: int
    ram_bytes: int
    pareto: bool = False  # no other candidate is cheaper (cycles) and at least as good (NMSE)

    @property
    def pouches(self) -> str:
        return ",".join(str(s + 1) for s in self.sensors)

    def to_dict(self) -> dict:
        return {
            **asdict(self),
            "sensors": list(self.sensors),
            "pouches": self.pouches,
            "tick_percent": 100.0 * self.cycles / TICK_CYCLES,
        }


def subsets(max_sensors: int = 5) -> list[tuple[int, ...]]:
    """Every non-empty subset of the five pouches (0-based), smallest first."""
    return [c for m in range(1, max_sensors + 1) for c in itertools.combinations(range(5), m)]


def search(
    trials: Sequence[Trial | str | os.PathLike[str]],
    lags: Sequence[int] = DEFAULT_LAGS,
    sensor_sets: Sequence[Sequence[int]] | None = None,
    alpha: float = 0.01,
    source: str = "auto",
    calibration: str | None = None,
) -> list[Candidate]:
    """Trains every sensor subset x lag count; candidates sorted by cycles, the Pareto front marked.

    Every configuration is trained and scored by the very pipeline ``host train --sensors S --lags L``
    runs (:func:`pneumarc.train.pipeline.train`), so a number in the table is the number that
    command prints. The cost of a configuration on the board:

    - **cycles** of the readout per tick on the atmega2560 (16 MHz, avr-gcc -Os): ``push`` (clamp,
      centre, store the m samples) plus ``estimate`` (the multiply-accumulate kernel, bias, rounding,
      shift 16, saturation), from the cost model :data:`CYCLE_MODEL`, a least-squares fit of
      ``cycles = a + b·m·L + c·m`` to the simavr benchmark's measurements (``bash
      tools/simavr/bench.sh``; :data:`MEASURED_CYCLES`, also in shared/readout_format.md §7). The
      four measured shapes are fitted to the cycle by a = 610.1, b = 33.84 per term and c = 96.0
      per sensor; a rounding shift other than 16 costs up to 13 more (shift 24 is the slowest).
    - **flash bytes** of the model's data: 2·m·L for the weight table (program memory on AVR) plus
      3·m for the sensors and centres (initialised data, copied to RAM at start-up) plus 18 for
      the rest of the model (bias, shift, lags, count, pointers). The code does not change with the
      shape.
    - **RAM bytes**: the history, 5 pouches x 2L samples x 2 bytes = 20·L (the mirrored ring buffer
      is sized for all five pouches whatever m is), plus the 3·m bytes of sensors and centres.
    """
    if not lags:
        raise PneumaError("--search-lags: give at least one lag count")
    sets = [tuple(s) for s in (sensor_sets if sensor_sets is not None else subsets())]
    trials = resolve_trials(trials)  # read once, trained on many times
    for s in sets:
        for n_lags in lags:
            check_lags(int(n_lags), len(s))
    found: list[Candidate] = []
    for s in sets:
        for n_lags in lags:
            r = train(trials, s, int(n_lags), alpha, source, calibration)
            m = len(s)
            found.append(
                Candidate(
                    tuple(s),
                    int(n_lags),
                    r.metrics["nmse_test_float"],
                    r.metrics["nmse_test_fixed"],
                    readout_cycles(m, int(n_lags)),
                    flash_bytes(m, int(n_lags)),
                    ram_bytes(m, int(n_lags)),
                )
            )
    found.sort(key=lambda c: (c.cycles, c.nmse_test_float))
    marked, best = [], float("inf")
    for c in found:
        pareto = c.nmse_test_float < best
        best = min(best, c.nmse_test_float)
        marked.append(Candidate(**{**asdict(c), "pareto": pareto}))
    return marked
