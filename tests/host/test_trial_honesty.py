"""Trials that say what they are (issue 11, part 4): ``host train`` and ``host study`` refuse a
trial that did not end normally, or whose files disagree with its sidecar, with one line saying
what happened and a flag to use it anyway; a sidecar that is not a JSON object and a CSV with a bad
cell are one-line errors naming the file (and the line as an editor numbers it)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from pneumarc.cli import main
from pneumarc.train.synthetic import synthetic_trial, write_trial
from pneumarc.trial import TrialWriter, integrity_problem, read_trial

SECONDS = 40.0  # margins of 10 s at each end leave 20 s: enough samples for 20 lags


def _good(folder: Path, name: str = "good") -> Path:
    return write_trial(folder / name, synthetic_trial(name, seconds=SECONDS, rng=5)).with_suffix("")


def _edit_meta(trial: Path, **changes: object) -> None:
    path = trial.with_suffix(".json")
    meta = json.loads(path.read_text())
    for k, v in changes.items():
        if v is _DROP:
            meta.pop(k, None)
        else:
            meta[k] = v
    path.write_text(json.dumps(meta))


_DROP = object()


def _cut_rows(trial: Path, keep: int) -> None:
    path = trial.with_suffix(".csv")
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[: keep + 1]))


def _add_rows(trial: Path, extra: int) -> None:
    path = trial.with_suffix(".csv")
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines + lines[-extra:]))


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        code = main(args)
    except SystemExit as e:
        code = int(e.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


# --- what the sidecar and the files say -----------------------------------------------------

PROBLEMS = [
    # (case, how the good trial is damaged, what the one-line refusal must say)
    (
        "stopped early",
        lambda t: _edit_meta(t, complete=False, stop_reason="link lost at t = 12.3 s"),
        "is incomplete: it stopped early: link lost at t = 12.3 s; its last row is at t = ",
    ),
    (
        "killed, no reason",
        lambda t: _edit_meta(t, complete=False, stop_reason=None),
        "its writer never finished (killed mid-write: no stop reason was recorded)",
    ),
    (
        "no complete key",
        lambda t: _edit_meta(t, complete=_DROP),
        "its sidecar has no 'complete' key, so nothing says the trial ended normally",
    ),
    ("complete is a string", lambda t: _edit_meta(t, complete="yes"), "is incomplete"),
    (
        "rows cut",
        lambda t: _cut_rows(t, 3000),
        "good.csv holds 3000 rows, its sidecar counts 4000: the files were changed or cut after the trial ended",
    ),
    ("rows added", lambda t: _add_rows(t, 7), "good.csv holds 4007 rows, its sidecar counts 4000"),
]


@pytest.mark.parametrize(("case", "damage", "says"), PROBLEMS, ids=[p[0] for p in PROBLEMS])
def test_train_refuses_a_trial_that_is_not_whole(case, damage, says, tmp_path: Path, capsys) -> None:
    trial = _good(tmp_path)
    damage(trial)
    out_dir = tmp_path / "model"
    code, out, err = _run(["train", str(trial), "--out", str(out_dir)], capsys)
    assert code == 2, (case, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "--allow-incomplete" in lines[0], err
    assert not out_dir.exists()  # nothing written


@pytest.mark.parametrize(("case", "damage", "says"), PROBLEMS[:1] + PROBLEMS[4:5], ids=["stopped early", "rows cut"])
def test_allow_incomplete_trains_and_says_so(case, damage, says, tmp_path: Path, capsys) -> None:
    trial = _good(tmp_path)
    damage(trial)
    code, out, err = _run(["train", str(trial), "--allow-incomplete", "--json"], capsys)
    assert code == 0, err
    assert says in err and "used anyway: --allow-incomplete" in err
    assert json.loads(out)["nmse_test_float"] > 0


def test_a_whole_trial_has_no_problem(tmp_path: Path) -> None:
    assert integrity_problem(read_trial(_good(tmp_path))) is None


def test_study_refuses_an_incomplete_trial_and_names_the_flag(tmp_path: Path, capsys) -> None:
    trial = _good(tmp_path)
    _edit_meta(trial, complete=False, stop_reason=None)
    code, _, err = _run(["study", str(trial)], capsys)
    assert code == 2
    assert "killed mid-write" in err and "--allow-incomplete" in err and len(err.strip().splitlines()) == 1


# --- a trial killed for real ----------------------------------------------------------------

WRITER = textwrap.dedent("""
    import sys, time
    from pneumarc.train.synthetic import synthetic_trial
    from pneumarc.trial import TrialWriter
    src = synthetic_trial("k", seconds=60.0, rng=9)
    w = TrialWriter(sys.argv[1], {"trial": {"topology": "sealed"}}, flush_every_s=0.05)
    names = list(src.ticks)
    for j in range(len(src)):
        w.write_tick({k: float(src.ticks[k][j]) for k in names})
        w.maybe_flush()
        if j == 3500:
            print("written", flush=True)
        if j >= 3500:
            time.sleep(0.001)
""")


def test_a_trial_killed_with_sigkill_is_refused_then_usable_on_request(tmp_path: Path, capsys) -> None:
    path = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "written"
        time.sleep(0.2)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["complete"] is False and meta["stop_reason"] is None
    code, _, err = _run(["train", str(path)], capsys)
    assert code == 2 and "killed mid-write" in err and "its last row is at t = " in err
    code, _, err = _run(["train", str(path), "--allow-incomplete"], capsys)
    assert code == 0 and "used anyway" in err


# --- files that are not what they claim -----------------------------------------------------

SIDECARS = [
    ("binary bytes", b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe", "not a trial sidecar (not UTF-8 text: byte "),
    ("a JSON array", b"[1, 2]", "not a trial sidecar (a JSON array, expected an object)"),
    ("null", b"null", "not a trial sidecar (a JSON null, expected an object)"),
    ("a string", b'"trial"', "not a trial sidecar (a JSON string, expected an object)"),
    ("a number", b"42", "not a trial sidecar (a JSON number, expected an object)"),
    ("torn JSON", b'{"format": "pneumarc-trial", "comp', "not valid JSON (line 1, column"),
    ("deep nesting", b"[" * 100_000, "not valid JSON"),
]


@pytest.mark.parametrize(("case", "content", "says"), SIDECARS, ids=[s[0] for s in SIDECARS])
@pytest.mark.parametrize("command", ["train", "study"])
def test_a_sidecar_that_is_not_a_json_object_is_one_line(case, content, says, command, tmp_path: Path, capsys) -> None:
    trial = _good(tmp_path)
    trial.with_suffix(".json").write_bytes(content)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    code, _, err = _run([command, str(trial)], capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "good.json" in lines[0], err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_a_sidecar_that_is_not_a_json_object_in_a_folder_is_skipped_not_fatal(tmp_path: Path, capsys) -> None:
    good = _good(tmp_path, "a")
    (tmp_path / "junk.json").write_bytes(b"\xff\xfe\x00binary")
    (tmp_path / "list.json").write_bytes(b"[1, 2]")
    code, _, err = _run(["study", str(tmp_path)], capsys)
    assert code == 0, err  # the folder's one trial is studied; the rest are not trial sidecars
    assert good.with_suffix(".json").exists()


CELLS = [
    # (case, line to put the bad cell on as an editor numbers it (1 = header), the cell, the message)
    ("a word", 3, "abc", "line 3, column 't_s': 'abc' is not a number"),
    ("a late word", 2501, "x1", "line 2501, column 't_s': 'x1' is not a number"),
]


@pytest.mark.parametrize(("case", "line", "cell", "says"), CELLS, ids=[c[0] for c in CELLS])
def test_a_bad_cell_names_the_line_as_an_editor_shows_it(case, line, cell, says, tmp_path: Path, capsys) -> None:
    trial = _good(tmp_path)
    path = trial.with_suffix(".csv")
    lines = path.read_text().splitlines(keepends=True)
    first, _, rest = lines[line - 1].partition(",")
    lines[line - 1] = f"{cell},{rest}"
    path.write_text("".join(lines))
    code, _, err = _run(["train", str(trial)], capsys)
    assert code == 2 and says in err and len(err.strip().splitlines()) == 1, err


def test_a_non_utf8_ticks_file_is_one_line(tmp_path: Path, capsys) -> None:
    trial = _good(tmp_path)
    path = trial.with_suffix(".csv")
    path.write_bytes(path.read_bytes()[:5000] + b"\xe9\xff" + path.read_bytes()[5000:])
    code, _, err = _run(["train", str(trial)], capsys)
    assert code == 2 and "good.csv: not a trial CSV (not UTF-8 text: byte 5000 is 0xe9)" in err


def test_a_writer_that_closes_incomplete_records_its_reason(tmp_path: Path) -> None:
    w = TrialWriter(tmp_path / "t", {})
    w.write_tick({"t_s": 0.0})
    w.close(False, "link lost at t = 0.01 s")
    problem = integrity_problem(read_trial(tmp_path / "t"))
    assert problem is not None and "it stopped early: link lost at t = 0.01 s" in problem
