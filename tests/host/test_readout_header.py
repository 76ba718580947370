"""``readout_weights.h`` from ``host train``: deterministic, self-checking, and what the firmware builds.

The generated header is compiled against the firmware's own readout.cpp (with its folder searched
before firmware/include, the checked-in header is never touched): g++ -fsyntax-only must pass, and
a program linking readout.cpp must accept the header's hash at start-up
(verifyDefaultReadoutModel) and estimate, tick by tick, what the host's emulation estimates.
Another format version, or dimensions that do not match the arrays, must not build.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pneumarc.cli import main
from pneumarc.errors import PneumaError
from pneumarc.train import check_header, emulate, generate_header, load, model_hash, parse_header, save, train
from train_helpers import CORE, REPO, compile_readout, write_synthetic


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic(tmp_path_factory.mktemp("trials"), "syn_a", seconds=50.0, rng=1)


@pytest.fixture(scope="module")
def readout(trial: Path):
    return train([trial], sensors=(1, 2, 4), lags=20)


@pytest.fixture(scope="module")
def header(readout) -> str:
    return generate_header(readout)


def test_same_model_same_bytes(trial: Path, readout, header: str, tmp_path: Path) -> None:
    assert generate_header(readout) == header
    assert generate_header(train([trial], sensors=(1, 2, 4), lags=20)) == header  # trained again from the file
    save(readout, tmp_path / "model.json")
    assert generate_header(load(tmp_path / "model.json")) == header  # reloaded from model.json
    assert generate_header(train([trial], sensors=(1, 2, 4), lags=20, alpha=0.02)) != header


def test_banner_and_metadata(trial: Path, readout, header: str) -> None:
    lines = header.splitlines()
    assert lines[0] == "// Readout weights, format v2 (shared/readout_format.md)."
    assert "GENERATED" in "\n".join(lines[:3])  # tools/test.sh's clang-format suite skips such files
    flat = " ".join(line[3:] for line in lines if line.startswith("//"))
    assert f"`host train {trial.as_posix()} --sensors 2,3,5 --lags 20 --alpha 0.01`" in flat
    assert not re.search(r"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", header), "no timestamp"
    m = readout.metrics
    for text in (
        f"trial: {trial.as_posix()} ({readout.trials[0]['rows']} rows, sha256 {readout.trials[0]['sha256'][:16]})",
        "sensors: P2, P3, P5 (indices 1, 2, 4), n_tau = 20 lags",
        "alpha = 0.01",
        f"test {m['nmse_test_float']:.6g} (float)",
        f"test {m['nmse_test_fixed']:.6g}",
        f"train {m['nmse_train']:.6g}",
        "no overflow for any input the ADCs can produce",
        "under 2^39",
    ):
        assert re.sub(r"\s+", " ", text) in re.sub(r"\s+", " ", flat), text
    assert "#define PNEUMARC_WEIGHTS_FORMAT 2\n" in header
    assert "constexpr bool kReadoutTrained = true;" in header
    assert "kReadoutSensors[kReadoutSensorCount] = {1, 2, 4};" in header
    assert f"kReadoutWeightsHash = 0x{model_hash(readout.fixed):08X}u;" in header
    for check in (
        "kReadoutSensorCount >= 1",
        "sizeof(kReadoutWeights) == 2 * kReadoutSensorCount * kReadoutLags",
        "kReadoutSensors[0] < kReadoutSensors[1] && kReadoutSensors[1] < kReadoutSensors[2]",
        "kReadoutSensorCount == 3 && kReadoutLags == 20",
        "kReadoutShift <= 30",
    ):
        assert check in header, check
    assert max(len(line) for line in lines) <= 120


def test_parse_header_reads_back_the_model(readout, header: str) -> None:
    parsed = parse_header(header)
    assert parsed.model == readout.fixed and parsed.trained and parsed.format_version == 2


def _write(folder: Path, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "readout_weights.h").write_text(text)
    return folder


def test_it_compiles_against_the_firmware(header: str, tmp_path: Path) -> None:
    done = compile_readout(_write(tmp_path / "ok", header))
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda t: t.replace("#define PNEUMARC_WEIGHTS_FORMAT 2", "#define PNEUMARC_WEIGHTS_FORMAT 1"),
            "not weights format v2",
        ),
        (
            lambda t: t.replace("#define PNEUMARC_WEIGHTS_FORMAT 2", "#define PNEUMARC_WEIGHTS_FORMAT 3"),
            "not weights format v2",
        ),
        (lambda t: t.replace("#define PNEUMARC_WEIGHTS_FORMAT 2\n", ""), "not weights format v2"),
        (
            lambda t: t.replace("constexpr uint8_t kReadoutLags = 20;", "constexpr uint8_t kReadoutLags = 21;"),
            "the shape this header was generated for",
        ),
        (
            lambda t: t.replace(
                "kReadoutSensors[kReadoutSensorCount] = {1, 2, 4};", "kReadoutSensors[kReadoutSensorCount] = {1, 4, 2};"
            ),
            "ascending",
        ),
    ],
)
def test_a_wrong_header_does_not_build(header: str, tmp_path: Path, edit, message: str) -> None:
    changed = edit(header)
    assert changed != header
    done = compile_readout(_write(tmp_path / "bad", changed))
    assert done.returncode != 0 and message in done.stderr, done.stderr[-2000:]


MAIN_CPP = r"""
#include <stdint.h>
#include <stdio.h>

#include "readout.h"
#include "readout_weights.h"

int main() {
  using namespace pneumarc;
  if (verifyDefaultReadoutModel() != Status::kOk) { printf("verify failed\n"); return 1; }
  printf("hash %u\n", static_cast<unsigned>(readoutModelHash(defaultReadoutModel())));
  static Readout<kReadoutLags> r;
  if (r.configure(defaultReadoutModel()) != Status::kOk) { printf("configure failed\n"); return 1; }
  int c[5];
  while (scanf("%d %d %d %d %d", &c[0], &c[1], &c[2], &c[3], &c[4]) == 5) {
    const int16_t raw[kMaxSensors] = {(int16_t)c[0], (int16_t)c[1], (int16_t)c[2], (int16_t)c[3], (int16_t)c[4]};
    ReadoutResult out;
    if (r.update(raw, &out) != Status::kOk) return 1;
    printf("%ld %d %d\n", (long)out.thetaMdeg, out.warming ? 1 : 0, out.saturated ? 1 : 0);
  }
  return 0;
}
"""


def _build_program(include: Path, out: Path) -> Path:
    src = out.parent / "main.cpp"
    src.write_text(MAIN_CPP)
    exe = out
    done = subprocess.run(
        [
            shutil.which("g++") or "g++",
            "-std=gnu++14",
            "-O1",
            f"-I{include}",
            f"-I{CORE}",
            str(src),
            str(CORE / "readout.cpp"),
            str(CORE / "status.cpp"),
            "-o",
            str(exe),
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return exe


def test_the_firmware_built_with_it_estimates_what_the_host_emulates(readout, header: str, tmp_path: Path) -> None:
    exe = _build_program(_write(tmp_path / "inc", header), tmp_path / "readout_main")
    rng = np.random.default_rng(5)
    centres = np.array([5000, 5000, 5000, 5000, 5000])
    raw = np.clip(centres + np.cumsum(rng.integers(-80, 81, size=(400, 5)), axis=0), -200, 32767)
    raw[50] = (-32768, 32767, -1, 0, 32767)  # full scale and the clamp too
    done = subprocess.run(
        [str(exe)], input="\n".join(" ".join(map(str, r)) for r in raw), capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == f"hash {readout.fixed.hash}", "the firmware accepted the header's hash at start-up"
    got = np.array([[int(v) for v in line.split()] for line in lines[1:]])
    want = emulate(readout.fixed, raw)
    assert got.shape == (400, 3)
    assert np.array_equal(got[:, 0], want.theta_mdeg) and np.array_equal(got[:, 1], want.warming)
    assert np.array_equal(got[:, 2], want.saturated)
    assert len(np.unique(got[:, 0])) > 100


def test_a_hash_that_does_not_match_is_refused_by_both(header: str, tmp_path: Path) -> None:
    m = re.search(r"(kReadoutWeights\[kReadoutSensorCount\]\[kReadoutLags\] = \{\n    \{)(-?\d+)", header)
    assert m
    changed = header[: m.start(2)] + str(int(m[2]) + 1) + header[m.end(2) :]
    with pytest.raises(PneumaError, match="hash to"):
        parse_header(changed)
    exe = _build_program(_write(tmp_path / "inc", changed), tmp_path / "readout_main")
    done = subprocess.run([str(exe)], input="", capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "verify failed" in done.stdout


def test_parse_refuses_other_format_versions(header: str) -> None:
    for other in (1, 3):
        changed = header.replace("#define PNEUMARC_WEIGHTS_FORMAT 2", f"#define PNEUMARC_WEIGHTS_FORMAT {other}")
        with pytest.raises(PneumaError, match=f"weights format {other}, made for an incompatible firmware"):
            parse_header(changed)
    with pytest.raises(PneumaError, match="not a readout weights header"):
        parse_header("int x;\n")


def test_check_header(header: str, tmp_path: Path) -> None:
    path = tmp_path / "readout_weights.h"
    path.write_text(header)
    assert check_header(path, header) is None
    path.write_text(header.replace("// Training metadata:", "// Training metadata (edited):"))
    assert "the same numbers, other comments" in check_header(path, header)
    checked_in = (REPO / "firmware" / "include" / "readout_weights.h").read_text()
    path.write_text(checked_in)
    stated = re.search(r"kReadoutWeightsHash = (0x[0-9A-F]{8})u;", checked_in)[1]
    assert f"other numbers (hash {stated}" in check_header(path, header)


def test_clang_format_leaves_it_alone(header: str, tmp_path: Path) -> None:
    exe = shutil.which("clang-format")
    assert exe, "clang-format is needed (tools/setup.sh installs it)"
    path = _write(tmp_path, header) / "readout_weights.h"
    done = subprocess.run(
        [exe, f"--style=file:{REPO / '.clang-format'}", "--dry-run", "-Werror", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr[-2000:]


def test_export_writes_the_same_bytes_and_checks(trial: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "model"
    assert main(["train", str(trial), "--sensors", "2,3,5", "--out", str(out)]) == 0
    written = (out / "readout_weights.h").read_bytes()
    assert main(["export", str(out), "--header", str(tmp_path / "again.h")]) == 0
    assert (tmp_path / "again.h").read_bytes() == written
    capsys.readouterr()
    assert main(["export", str(out / "model.json"), "--check", str(out / "readout_weights.h")]) == 0
    assert "is up to date" in capsys.readouterr().out
    assert main(["train", str(trial), "--sensors", "2,3,5", "--check", str(out / "readout_weights.h")]) == 0
    (tmp_path / "again.h").write_text(written.decode().replace("n_tau = 20", "n_tau = twenty"))
    assert main(["export", str(out), "--check", str(tmp_path / "again.h")]) == 1
    assert "first difference on line" in capsys.readouterr().err
