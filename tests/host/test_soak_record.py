"""A fixed slice of tools/soak_record.py: 3 consecutive 10 s recordings against an unpaced
``host sim``, with a busy process beside them, all complete (the soak itself: 50 x 60 s)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.usefixtures("native")

TOOL = Path(__file__).resolve().parents[2] / "tools" / "soak_record.py"


def load_tool():
    spec = importlib.util.spec_from_file_location("soak_record", TOOL)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_three_recordings_in_a_row_under_load_all_complete(tmp_path) -> None:
    lines: list[str] = []
    runs = load_tool().soak(runs=3, duration_s=10.0, load=1, folder=tmp_path, log=lines.append)
    print("\n".join(lines))
    assert [r.exit_code for r in runs] == [0, 0, 0], "\n".join(lines)
    assert all(r.keep_alive.get("failed_pings") == 0 for r in runs)
    assert len(list(tmp_path.glob("run_*.json"))) == 3
