"""A fixed slice of damaged lab-layout logs through ``host import`` with no mapping: every one either
imports (exit 0) or is refused in one line (exit 2), never a traceback or a stray warning."""

from __future__ import annotations

import random

import numpy as np
import pytest

from import_helpers import WIRING_478, WIRING_3678, Rig, raw_columns, write_csv
from pneumarc.cli import main

CASES = 40


def damaged_log(path, seed: int):
    rng = random.Random(seed)
    rig = Rig(rows=rng.choice([1, 2, 5, 30, 200]), seed=seed, hold=rng.choice([1, 3]))
    cols = raw_columns(
        rig,
        rng.choice([[3, 6, 7, 8], [4, 7, 8], [4]]),
        rng.choice([WIRING_3678, WIRING_478]),
        mocap=rng.choice(["mocap_N_", "mocapN", "numbered"]),
        numbered=rng.random() < 0.3,
        commands=rng.random() < 0.7,
    )
    names = list(cols)
    for _ in range(rng.randint(0, 6)):  # odd cells: missing, zero, huge, negative, infinite
        c = rng.choice(names)
        cols[c] = cols[c].copy()
        cols[c][rng.randrange(len(cols[c]))] = rng.choice([np.nan, 0.0, 1e30, -5.0, np.inf])
    if rng.random() < 0.2:
        del cols[rng.choice(names)]
    src = write_csv(path, cols)
    if rng.random() < 0.3:  # a line cut short anywhere (a torn write, or a broken row inside)
        lines = src.read_text().splitlines()
        j = rng.randrange(len(lines))
        lines[j] = lines[j][: rng.randrange(len(lines[j]) + 1)]
        src.write_text("\n".join(lines) + "\n")
    return src


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("seed", range(CASES))
def test_a_damaged_log_imports_or_is_refused_in_one_line(tmp_path, capsys, seed: int) -> None:
    src = damaged_log(tmp_path / "log.csv", seed)
    rc = main(["import", str(src), "--out", str(tmp_path / "t"), "--no-mocap-ok"])
    _, err = capsys.readouterr()
    assert rc in (0, 2), err
    if rc == 2:
        assert err.startswith("host import: error: ") and err.count("\n") == 1, err
        assert not list(tmp_path.glob("t*"))
    else:
        assert err == ""
