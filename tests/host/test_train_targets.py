"""A fixed-point model that misses its accuracy targets writes nothing and exits 3, unless accepted.

The missing trial is synthetic with θ shrunk until the float readout's residual is below 1 mdeg rms:
θ̂ leaves the firmware in whole millidegrees, whose rounding alone adds 1/12 mdeg² to the squared
error, so +0.1 % NMSE (the target) cannot be met by any weights (tests/host/data/quant_corpus/README.md).
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from pneumarc.cli import main
from pneumarc.train.synthetic import synthetic_trial, write_trial


def run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("targets")
    met = synthetic_trial(folder / "met", 60.0, 3)
    write_trial(folder / "met", met)
    missed = synthetic_trial(folder / "missed", 60.0, 3)
    missed.ticks["theta_deg"] = 5 + (missed.ticks["theta_deg"] - 5) * 0.002  # residual ~0.6 mdeg rms
    write_trial(folder / "missed", missed)
    return {"met": folder / "met", "missed": folder / "missed"}


CASES = [  # trial, options, exit status, files written, text in the header's banner
    ("missed", ["--out", "{d}/m"], 3, [], None),
    ("missed", ["--header", "{d}/h.h"], 3, [], None),
    ("missed", ["--out", "{d}/m", "--json"], 3, [], None),
    ("missed", ["--header", "{d}/old.h", "--overwrite"], 3, [], None),  # the existing file is left as it was
    (
        "missed",
        ["--out", "{d}/m", "--accept-missed-targets"],
        0,
        ["m/model.json", "m/readout_weights.h"],
        "WARNING: TARGETS MISSED, accepted with --accept-missed-targets",
    ),
    ("met", ["--out", "{d}/m"], 0, ["m/model.json", "m/readout_weights.h"], None),
]


@pytest.mark.parametrize(
    ("trial", "options", "status", "written", "banner"), CASES, ids=[f"{c[0]} {' '.join(c[1])}" for c in CASES]
)
def test_missed_targets_exit_3_and_write_nothing_unless_accepted(
    trials: dict[str, Path],
    tmp_path: Path,
    trial: str,
    options: list[str],
    status: int,
    written: list[str],
    banner: str | None,
) -> None:
    (tmp_path / "old.h").write_text("keep me\n", encoding="utf-8")
    code, out, err = run(["train", str(trials[trial]), *[o.format(d=tmp_path) for o in options]])
    assert code == status, err
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file()) == sorted(
        ["old.h", *written]
    )
    assert (tmp_path / "old.h").read_text(encoding="utf-8") == "keep me\n"
    if status == 3:
        assert err.count("\n") == 1 and err.startswith("host train: nothing written: the fixed-point model misses")
        assert "--accept-missed-targets" in err
        if "--json" in options:
            s = json.loads(out)
            assert s["written"] == [] and s["targets"]["met"] is False and "misses its targets" in s["refused"]
        else:
            assert "TARGETS MISSED" in out
    header = tmp_path / "m" / "readout_weights.h"
    if header.exists():
        text = header.read_text(encoding="utf-8")
        assert (banner in text) if banner else ("TARGETS MISSED" not in text)
        assert ("--accept-missed-targets`" in text) == (banner is not None)  # in the command that regenerates it


def test_export_of_an_accepted_model_needs_the_flag_too(trials: dict[str, Path], tmp_path: Path) -> None:
    code, _, err = run(["train", str(trials["missed"]), "--out", str(tmp_path / "m"), "--accept-missed-targets"])
    assert code == 0, err
    code, _, err = run(["export", str(tmp_path / "m"), "--header", str(tmp_path / "e.h")])
    assert code == 3 and not (tmp_path / "e.h").exists() and err.count("\n") == 1 and "misses its targets" in err
    code, _, err = run(["export", str(tmp_path / "m"), "--header", str(tmp_path / "e.h"), "--accept-missed-targets"])
    assert code == 0, err
    assert (tmp_path / "e.h").read_bytes() == (tmp_path / "m" / "readout_weights.h").read_bytes()


@pytest.mark.parametrize("edit", ["weights", "hash", "scheme", "centres"])
def test_an_edited_error_feedback_model_is_refused_on_export(
    trials: dict[str, Path], tmp_path: Path, edit: str
) -> None:
    code, _, err = run(["train", str(trials["met"]), "--out", str(tmp_path / "m")])
    assert code == 0, err
    path = tmp_path / "m" / "model.json"
    doc = json.loads(path.read_text(encoding="utf-8"))
    fixed = doc["training"]["fixed"]
    assert fixed["scheme"] == "error-feedback"
    if edit == "weights":
        fixed["model"]["weights"][0][0] += 1
    elif edit == "hash":
        fixed["model"]["hash"] = "0x00000000"
    elif edit == "scheme":
        fixed["scheme"] = "best"
    else:
        fixed["model"]["centres"][0] += 1
    path.write_text(json.dumps(doc), encoding="utf-8")
    before = path.read_bytes()
    code, out, err = run(["export", str(tmp_path / "m"), "--header", str(tmp_path / "e.h")])
    assert code == 2 and err.count("\n") == 1 and "model.json" in err and not (tmp_path / "e.h").exists()
    assert path.read_bytes() == before
