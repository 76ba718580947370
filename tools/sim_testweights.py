#!/usr/bin/env python3
"""Non-trivial readout models for the virtual rig's acceptance tests, and the boards built with them.

The checked-in firmware/include/readout_weights.h is whatever `host train` last made from the
fixture in shared/fixtures/; the acceptance tests want models that do not change with it, of
other shapes (p1p2p5 below) and shifts. This script writes weights headers of format v2
(shared/readout_format.md) with pseudo-random weights under tests/sim/weights/, and builds both
boards against them:

    python3 tools/sim_testweights.py            # write the headers
    python3 tools/sim_testweights.py --check    # exit 1 if a checked-in header is not what this writes
    python3 tools/sim_testweights.py --build    # build both boards with each into build/sim-testweights/

The models (MODELS below):

- ``all5``: all 5 sensors x 20 lags, shift 12, bias about +10 deg;
- ``p1p2p5``: pouches P1, P2, P5 x 20 lags, shift 14, bias about -5 deg. On the virtual rig the
  simavr board's conversion round crosses the plant's 10 ms step (its tick grid starts 5-6.5 ms
  into the step, later with more weights to hash at start-up; the native board's 0.7 ms), and
  its P3 and P4 sample the next step's pressures. So with all five sensors the two boards' count
  histories never agree over a whole window; P1, P2 and P5 are sampled in the same step on both,
  this model's windows do agree, and the acceptance test compares the two boards' θ̂ there.

Weights are uniform in [-6000, 6000] (at shift 12, up to 1.5 mdeg per count per term, the order
of a fitted model's), centres a few tens of counts from the counts the twin's pouches show at
rest with sealed columns at P0 = 2 psi. The numbers come from a fixed-seed splitmix64, so the
headers are the same on every machine and Python (no timestamp). They estimate nothing:
kReadoutTrained stays false.

--build puts everything under build/sim-testweights/, never over the default boards:

- native, per model: ``make -C sim native OUT=build/sim-testweights/NAME
  SIM_CXX="g++ -iquote tests/sim/weights/NAME"`` -> build/sim-testweights/NAME/libboard_native.so
  (the library the rig loads, as for `host sim`).
  sim/native.mk is unchanged; ``-iquote`` directories are searched for
  ``#include "readout_weights.h"`` before every ``-I`` directory (firmware/include among them),
  so the test header wins whatever the -I order.
- avr: ``make -C sim avr-board OUT=build/sim-testweights`` once (the simavr program does not depend
  on the weights), and per model the Mega image with PlatformIO, ``PLATFORMIO_BUILD_DIR=
  build/sim-testweights/NAME/pio PLATFORMIO_BUILD_FLAGS="-iquote tests/sim/weights/NAME"`` ->
  build/sim-testweights/NAME/pio/offline_megaatmega2560/firmware.elf. SCons does not see the
  header through ``-iquote``, so this script wipes that build dir when the header changes.

The firmware reports its header's hash in the info frame (weights_hash); the acceptance test
checks it, which shows that the override took.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "host"))

from pneumarc.train.fixed import FORMAT_VERSION, FixedModel, model_hash  # noqa: E402
from pneumarc.train.header import render_header  # noqa: E402

WEIGHTS_DIR = REPO / "tests" / "sim" / "weights"
OUT = REPO / "build" / "sim-testweights"
PIO_ENV = "offline_megaatmega2560"
COMMAND = "python3 tools/sim_testweights.py"

WEIGHT_LIMIT = 6000
# Counts of pouches P1..P5 at rest on the twin (sealed, P0 = 2 psi, seed 5; 0.5-4.5 V over
# 0-30 psi, 187.5 uV per count): its per-pouch charge gains and biases put them at 4045-4537.
TWIN_REST_COUNTS = (4537, 4406, 4122, 4311, 4045)
CENTRE_JITTER = 40  # centres within +-40 counts of those: d takes both signs during a trial


@dataclass(frozen=True)
class Spec:
    """What a model is drawn from."""

    name: str
    seed: int
    sensors: tuple[int, ...]
    lags: int
    shift: int
    bias_mdeg: int
    about: str


SPECS = (
    Spec("all5", 0x5EED_7E57_3E1C_0001, (0, 1, 2, 3, 4), 20, 12, 10_000, "every one of the five pouches and every lag"),
    Spec(
        "p1p2p5",
        0x5EED_7E57_3E1C_0002,
        (0, 1, 4),
        20,
        14,
        -5_000,
        "pouches P1, P2, P5, the ones both virtual-rig boards sample in the same plant step",
    ),
)


def _splitmix64(state: int):
    """Sebastiano Vigna's splitmix64: the same integers on every platform."""
    mask = (1 << 64) - 1
    while True:
        state = (state + 0x9E3779B97F4A7C15) & mask
        z = state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        yield z ^ (z >> 31)


def model(spec: Spec) -> FixedModel:
    rand = _splitmix64(spec.seed)

    def uniform(lo: int, hi: int) -> int:  # inclusive; the modulo bias of 2^64 is irrelevant here
        return lo + next(rand) % (hi - lo + 1)

    centres = tuple(TWIN_REST_COUNTS[s] + uniform(-CENTRE_JITTER, CENTRE_JITTER) for s in spec.sensors)
    weights = tuple(tuple(uniform(-WEIGHT_LIMIT, WEIGHT_LIMIT) for _ in range(spec.lags)) for _ in spec.sensors)
    bias = spec.bias_mdeg * (1 << spec.shift) + uniform(1, (1 << spec.shift) - 1)  # not a multiple of 2^shift
    return FixedModel(spec.sensors, spec.lags, centres, weights, bias, spec.shift)


def header_path(spec: Spec) -> Path:
    return WEIGHTS_DIR / spec.name / "readout_weights.h"


def render(spec: Spec) -> str:
    """The header of ``spec``'s model: pneumarc.train.header's layout, under a banner that says
    these are test weights."""
    m = model(spec)
    about = "\n".join(
        "// " + line
        for line in textwrap.wrap(
            f'TEST WEIGHTS "{spec.name}" for the virtual rig\'s acceptance tests (tests/host/test_sim_acceptance.py), '
            f"not a trained model: pseudo-random weights (splitmix64, seed 0x{spec.seed:016X}) that make the on-chip "
            f"readout's output depend on {spec.about}. They estimate nothing.",
            width=117,
            break_on_hyphens=False,
        )
        + [f"Build the boards with it by `{COMMAND} --build`."]
    )
    pouches = ", ".join(f"P{s + 1}" for s in m.sensors)
    rest = ", ".join(str(TWIN_REST_COUNTS[s]) for s in m.sensors)
    banner = f"""\
// Readout weights, format v{FORMAT_VERSION} (shared/readout_format.md).
//
// GENERATED by `{COMMAND}`. Do not edit; regenerate with that command.
//
{about}
//
// Training metadata: none (test weights).
//   sensors:  {pouches} (indices {", ".join(map(str, m.sensors))}), n_tau = {m.lags} lags at 100 Hz
//   weights:  uniform integers in [-{WEIGHT_LIMIT}, {WEIGHT_LIMIT}]
//   centres:  within +-{CENTRE_JITTER} counts of the twin's counts at rest (sealed, P0 = 2 psi): {rest}
//   bias:     about {spec.bias_mdeg} mdeg; shift: {m.shift}"""
    return render_header(m, banner, trained=False)


class BuildError(Exception):
    """A board could not be built; the message names the command and its last line of output."""


def _run(cmd: list[str], env: dict | None = None, timeout: float = 900) -> None:
    shown = " ".join(cmd)
    try:
        done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError as e:
        raise BuildError(f"`{shown}`: {e.filename} is not installed") from e
    except subprocess.TimeoutExpired as e:
        raise BuildError(f"`{shown}` took over {timeout:.0f} s") from e
    if done.returncode != 0:
        lines = [ln.strip() for ln in (done.stderr + done.stdout).splitlines() if ln.strip()]
        raise BuildError(f"`{shown}` failed: {lines[-1] if lines else 'no output'}")


def _newest_mtime(paths: list[Path]) -> float:
    return max((p.stat().st_mtime for p in paths if p.is_file()), default=0.0)


def _firmware_sources(header: Path) -> list[Path]:
    """What the Mega image is made of (the same list as sim/avr.mk's AVR_FW_SRCS), and the header."""
    globs = [
        "firmware/src/*",
        "firmware/include/*",
        "firmware/lib/*/src/*",
        "platforms/avr/*.json",
        "platforms/avr/boards/*",
        "platforms/avr/builder/*",
    ]
    return [REPO / "platformio.ini", header, *(p for g in globs for p in REPO.glob(g))]


@dataclass(frozen=True)
class Boards:
    """The command lines of the two boards built with one model."""

    native: list[str]
    avr: list[str]


def build(name: str) -> Boards:
    """Builds both boards against the header of model ``name``; returns their command lines."""
    spec = next((s for s in SPECS if s.name == name), None)
    if spec is None:
        raise BuildError(f"no test model {name!r}: expected one of {', '.join(s.name for s in SPECS)}")
    header = header_path(spec)
    if not header.is_file():
        raise BuildError(f"{header.relative_to(REPO)} is missing: write it with `{COMMAND}`")
    quote = f"-iquote {header.parent}"
    out = OUT / name
    cxx = os.environ.get("SIM_CXX", "g++")
    _run(["make", "-s", "-C", "sim", f"OUT={OUT}", f"{OUT}/board_avr"])
    _run(["make", "-s", "-C", "sim", f"OUT={out}", f"SIM_CXX={cxx} {quote}", f"{out}/libboard_native.so"])
    pio_dir = out / "pio"
    elf = pio_dir / PIO_ENV / "firmware.elf"
    stamp = out / "pio.header.sha256"
    digest = hashlib.sha256(header.read_bytes() + quote.encode()).hexdigest()
    if not stamp.is_file() or stamp.read_text().strip() != digest:
        shutil.rmtree(pio_dir, ignore_errors=True)  # SCons cannot see the header through -iquote
    if not elf.is_file() or elf.stat().st_mtime < _newest_mtime(_firmware_sources(header)):
        env = dict(os.environ, PLATFORMIO_BUILD_DIR=str(pio_dir), PLATFORMIO_BUILD_FLAGS=quote)
        _run([sys.executable, "tools/pio_offline.py", "run", "-e", PIO_ENV], env=env)
        if not elf.is_file():
            raise BuildError(f"PlatformIO finished but {elf} is not there")
        elf.touch()
        stamp.write_text(digest + "\n")
    return Boards([str(out / "libboard_native.so")], [str(OUT / "board_avr"), str(elf)])


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="compare the checked-in headers, write nothing")
    parser.add_argument("--build", action="store_true", help="build both boards against each header")
    args = parser.parse_args(argv)
    failed = 0
    for spec in SPECS:
        header, text = header_path(spec), render(spec)
        shown = header.relative_to(REPO)
        if args.check:
            if not header.is_file() or header.read_text() != text:
                print(f"{shown} is not what `{COMMAND}` writes", file=sys.stderr)
                failed += 1
        elif args.build:
            try:
                boards = build(spec.name)
            except BuildError as e:
                print(f"sim_testweights: {spec.name}: {e}", file=sys.stderr)
                failed += 1
                continue
            print(f"{spec.name} native: {' '.join(boards.native)}")
            print(f"{spec.name} avr:    {' '.join(boards.avr)}")
        else:
            header.parent.mkdir(parents=True, exist_ok=True)
            header.write_text(text)
            print(f"wrote {shown} (hash 0x{model_hash(model(spec)):08X})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
