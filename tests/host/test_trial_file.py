"""The trial file (shared/trial_format.md): written incrementally, read back by pandas and by us."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from pneumarc.errors import PneumaError
from pneumarc.trial import FORMAT_VERSION, TrialWriter, read_trial, tick_columns


def rows(n: int) -> list[dict]:
    return [
        {
            "t_s": i / 100,
            "device_time_us": 667 + 10_000 * i,
            "seq": i % 65536,
            "count_1": 2667 + i,
            "p1_psi": (2667 + i) * 1.40625e-3 - 3.75,
            "theta_deg": None if i % 5 == 0 else 0.1 * i,
            "mocap_valid": int(i % 5 != 0),
            "rb3_qw": 1.0,
        }
        for i in range(n)
    ]


def test_round_trip_matches_pandas(tmp_path) -> None:
    w = TrialWriter(tmp_path / "t", {"trial": {"topology": "sealed"}})
    for r in rows(250):
        w.write_tick(r)
    w.close(True, "done")
    ours = read_trial(tmp_path / "t.csv")
    theirs = pd.read_csv(tmp_path / "t.csv")
    assert list(theirs.columns) == [c.name for c in tick_columns()]
    for name in theirs.columns:
        np.testing.assert_array_equal(ours.ticks[name], theirs[name].to_numpy(dtype=float), err_msg=name)
    assert math.isnan(ours.ticks["theta_deg"][0]) and ours.ticks["theta_deg"][1] == pytest.approx(0.1)
    meta = json.loads((tmp_path / "t.json").read_text())
    assert meta["complete"] and meta["counts"]["rows"] == 250 and meta["format_version"] == FORMAT_VERSION
    assert set(meta["columns"]) == set(theirs.columns) and meta["columns"]["p1_psi"]["unit"] == "psi"


def test_an_unfinished_trial_reads_back(tmp_path) -> None:
    now = [0.0]
    w = TrialWriter(tmp_path / "t", {}, flush_every_s=1.0, clock=lambda: now[0])
    for i, r in enumerate(rows(300)):
        w.write_tick(r)
        now[0] = i / 100
        w.maybe_flush()
    # the process dies here: no close(); the files hold what the last flush wrote, and a torn line
    with open(tmp_path / "t.csv", "a") as f:
        f.write("3.01,30677")
    back = read_trial(tmp_path / "t")
    assert back.meta["complete"] is False
    assert 200 <= len(back) <= 300 and back.meta["counts"]["rows"] <= len(back)
    assert pd.read_csv(tmp_path / "t.csv").shape[0] == len(back) + 1  # pandas keeps the torn row


def test_existing_trial_is_refused_unless_overwrite(tmp_path) -> None:
    TrialWriter(tmp_path / "t", {}).close(True, "done")
    with pytest.raises(PneumaError, match="exists: choose another --out, or pass --overwrite"):
        TrialWriter(tmp_path / "t.csv", {})
    TrialWriter(tmp_path / "t", {}, overwrite=True).close(True, "done")


def test_other_format_versions_are_refused(tmp_path) -> None:
    TrialWriter(tmp_path / "t", {}).close(True, "done")
    meta = json.loads((tmp_path / "t.json").read_text())
    meta["format_version"] = FORMAT_VERSION + 1
    (tmp_path / "t.json").write_text(json.dumps(meta))
    with pytest.raises(PneumaError, match=f"trial format version {FORMAT_VERSION + 1}, this host reads"):
        read_trial(tmp_path / "t")


def test_every_column_is_documented() -> None:
    """Each column is in the table by name, or inside a documented range such as `count_1` … `count_5`."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "shared" / "trial_format.md").read_text()
    ranges = re.findall(r"`(\w*?)(\d)(\w*)` … `\1(\d)\3`", doc)
    for c in tick_columns((1,)):
        stem = c.name.replace("rb1_", "rbN_")
        in_range = any(
            re.fullmatch(rf"{a}(\d){b}", c.name) and lo <= re.fullmatch(rf"{a}(\d){b}", c.name)[1] <= hi
            for a, lo, b, hi in ranges
        )
        assert f"`{stem}`" in doc or f"`{c.name}`" in doc or in_range, c.name
