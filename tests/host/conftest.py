"""Shared inputs of the host tests, none of them made by pneumarc itself:

- the golden vectors of shared/golden/frames.tsv (fixture ``golden``; ``golden_ok`` and
  ``golden_bad`` parametrize a test over the valid and the invalid ones);
- the reference encoder of tools/make_golden.py, which built those vectors with struct,
  binascii.crc_hqx and the cobs package (fixture ``reference``, and ``ref_wire`` to build
  the wire bytes of any frame);
- the generated reference shared/wire_format.md, parsed (fixture ``wire_md``);
- the virtual rig's board commands (fixtures ``native`` and ``avr``: built by ``make -C sim``
  if missing; the test is skipped, saying why, when a board cannot be built here).
"""

from __future__ import annotations

import importlib.util
import re
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[2]
GOLDEN_TSV = REPO / "shared" / "golden" / "frames.tsv"
WIRE_MD = REPO / "shared" / "wire_format.md"
MAKE_GOLDEN = REPO / "tools" / "make_golden.py"


@dataclass(frozen=True)
class GoldenVector:
    """One line of frames.tsv. ``fields`` has every value as a tuple (the TSV does not tell
    a scalar from a one-element array), header fields included; empty for invalid vectors."""

    name: str
    expect: str
    wire: bytes
    fields: dict[str, tuple[int, ...]]


def load_golden() -> list[GoldenVector]:
    out = []
    for line in GOLDEN_TSV.read_text().splitlines():
        if not line or line.startswith("#"):
            continue
        name, expect, hexbytes, fields = line.split("\t")
        values = {}
        if fields != "-":
            for item in fields.split(" "):
                key, _, val = item.partition("=")
                values[key] = tuple(int(v) for v in val.split(","))
        out.append(GoldenVector(name, expect, bytes.fromhex(hexbytes), values))
    return out


GOLDEN = load_golden()


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    for fixture, keep in (("golden_ok", lambda v: v.expect == "ok"), ("golden_bad", lambda v: v.expect != "ok")):
        if fixture in metafunc.fixturenames:
            vectors = [v for v in GOLDEN if keep(v)]
            metafunc.parametrize(fixture, vectors, ids=[v.name for v in vectors])


@pytest.fixture(scope="session")
def golden() -> list[GoldenVector]:
    return GOLDEN


@pytest.fixture(scope="session")
def reference() -> ModuleType:
    """tools/make_golden.py as a module: an encoder independent of pneumarc.wire."""
    spec = importlib.util.spec_from_file_location("make_golden_reference", MAKE_GOLDEN)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def ref_wire(reference: ModuleType):
    """ref_wire(name, seq, time_us, values) -> the wire bytes, delimiter included, by make_golden.py."""

    def build(name: str, seq: int, time_us: int, values: dict) -> bytes:
        return reference.wire(reference.frame_body(name, seq, time_us, values))

    return build


@dataclass(frozen=True)
class MdFrame:
    id: int
    direction: str
    payload_size: int
    frame_size: int


@dataclass(frozen=True)
class WireMd:
    max_frame_bytes: int
    frames: dict[str, MdFrame]
    enums: dict[str, dict[str, int]]
    flags: dict[str, dict[str, int]]  # bit numbers


@pytest.fixture(scope="session")
def wire_md() -> WireMd:
    """shared/wire_format.md (written by tools/gen_wire.py) read back as numbers."""
    text = WIRE_MD.read_text()
    max_bytes = int(re.search(r"A frame is at most (\d+) bytes before COBS", text).group(1))
    frames = {
        m["name"]: MdFrame(int(m["id"]), m["dir"], int(m["payload"]), int(m["frame"]))
        for m in re.finditer(
            r"^## `(?P<name>\w+)` \(type (?P<id>\d+), (?P<dir>device|host) to \w+\)\n\n"
            r".*?Payload (?P<payload>\d+) bytes, (?P<frame>\d+) with header and CRC\.",
            text, re.M | re.S)
    }

    def listing(section: str, value: str) -> dict[str, dict[str, int]]:
        body = text.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
        return {m[1]: {k: int(v) for k, v in re.findall(rf"(\w+) = {value}", m[2])}
                for m in re.finditer(r"^- `(\w+)`: (.*)$", body, re.M)}

    return WireMd(max_bytes, frames, listing("Enums", r"(\d+)"), listing("Flags", r"bit (\d+)"))


def _board(backend: str) -> list[str]:
    from pneumarc.errors import PneumaError
    from pneumarc.sim.board import board_command

    try:
        return board_command(backend)
    except PneumaError as e:
        pytest.skip(f"the {'simavr' if backend == 'avr' else backend} board cannot be built here: {e}")


@pytest.fixture(scope="session")
def native() -> list[str]:
    return _board("native")


@pytest.fixture(scope="session")
def avr() -> list[str]:
    return _board("avr")
