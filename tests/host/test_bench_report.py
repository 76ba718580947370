"""The bench report: verdicts, the table's last line naming what failed, the day's folder."""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

import pytest

from pneumarc.bench.report import BenchReport, Check, Limit
from pneumarc.errors import PneumaError

NOISE = Limit("noise_sd", 0.01, "psi", "a test limit")
WHEN = datetime(2026, 12, 21, 9, 5, 7, tzinfo=timezone.utc)


def report(*verdicts: str) -> BenchReport:
    checks = [Check(f"P{i + 1}", "noise SD", 0.002 * (i + 1), "psi", v, NOISE) for i, v in enumerate(verdicts)]  # type: ignore[arg-type]
    return BenchReport("zero", checks, data={"seconds": 10.0}, started=WHEN)


def test_a_report_passes_when_nothing_failed_and_a_skip_does_not_fail_it() -> None:
    r = report("PASS", "SKIP", "PASS")
    assert r.passed and r.verdict == "PASS"
    assert r.summary() == "bench zero: PASS (3 checks)"


def test_the_last_line_names_each_failed_subject_once() -> None:
    r = report("PASS", "FAIL", "PASS", "FAIL")
    assert not r.passed
    last = r.table().splitlines()[-1]
    assert last == "bench zero: FAIL (2 of 4 checks: P2, P4)"
    header = r.table().splitlines()[0].split()
    assert header == ["check", "subject", "quantity", "value", "unit", "limit", "verdict", "note"]


def test_the_report_lands_in_the_days_folder_with_its_limits_and_sources(tmp_path: Path) -> None:
    r = report("PASS", "FAIL")
    paths = r.write(tmp_path)
    assert paths == [tmp_path / "2026-12-21" / "090507_zero.json"]
    d = json.loads(paths[0].read_text())
    assert d["verdict"] == "FAIL" and d["started_utc"] == "2026-12-21T09:05:07+00:00"
    assert d["limits"] == [{"name": "noise_sd", "value": 0.01, "unit": "psi", "source": "a test limit"}]
    assert [c["verdict"] for c in d["checks"]] == ["PASS", "FAIL"]
    assert d["checks"][1]["limit"]["source"] == "a test limit"
    assert d["data"] == {"seconds": 10.0}


def test_a_picture_is_drawn_beside_the_json(tmp_path: Path) -> None:
    drawn: list[Path] = []

    def figure(path: Path) -> None:
        drawn.append(path)
        path.write_bytes(b"\x89PNG")

    paths = report("PASS").write(tmp_path, figure)
    assert [p.name for p in paths] == ["090507_zero.json", "090507_zero.png"]
    assert drawn == [paths[1]] and paths[1].exists()


def test_an_unwritable_folder_is_one_line(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(PneumaError, match="cannot write the bench report") as e:
        report("PASS").write(blocker)
    assert "\n" not in str(e.value)
