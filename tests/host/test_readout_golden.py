"""The host's emulation of the integer readout against shared/golden/readout_vectors.tsv.

The same file is read by the firmware's native test (tests/firmware/test_readout_golden), and its
expected values come from tools/simavr/readout_ref.py, plain Python integers written from
shared/readout_format.md (via tools/make_readout_golden.py), so the firmware and
``pneumarc.train.emulate`` are held to the same bits by a third implementation. The hashes in the
spec page's own examples are checked as written there.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from pneumarc.train import FixedModel, emulate, emulate_windows, model_hash, parse_header

REPO = Path(__file__).resolve().parents[2]
GOLDEN = REPO / "shared" / "golden" / "readout_vectors.tsv"


@dataclass(frozen=True)
class Case:
    name: str
    kind: str
    fields: dict[str, list[int]]

    def model(self) -> FixedModel:
        f = self.fields
        m, lags = len(f["sensors"]), f["lags"][0]
        weights = np.array(f["weights"]).reshape(m, lags)
        return FixedModel.of(f["sensors"], lags, f["centres"], weights, f["bias"][0], f["shift"][0])

    def raw(self) -> np.ndarray:
        return np.array(self.fields["raw"], dtype=np.int64).reshape(-1, 5)


def load() -> list[Case]:
    out = []
    for line in GOLDEN.read_text().splitlines():
        if not line or line.startswith("#"):
            continue
        name, kind, fields = line.split("\t")
        values = {}
        for item in fields.split(" "):
            key, _, val = item.partition("=")
            values[key] = [int(v) for v in val.split(",")]
        out.append(Case(name, kind, values))
    return out


CASES = load()


def test_the_file_is_what_its_generator_writes() -> None:
    spec = importlib.util.spec_from_file_location("make_readout_golden", REPO / "tools" / "make_readout_golden.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    text, count = module.render()
    assert GOLDEN.read_text() == text, "regenerate with `python3 tools/make_readout_golden.py`"
    assert count == len(CASES) >= 60


def test_the_cases_cover_what_they_claim() -> None:
    assert {c.kind for c in CASES} == {"spec", "random", "realistic", "adversarial"}
    assert {c.fields["lags"][0] for c in CASES} == {1, 2, 3, 7, 20, 40, 64, 102}
    sat = np.concatenate([c.fields["saturated"] for c in CASES])
    warm = np.concatenate([c.fields["warming"] for c in CASES])
    assert 50 < sat.sum() < len(sat) - 1000 and warm.sum() > 100
    by_name = {c.name: c for c in CASES}
    big = by_name["acc_max_positive_510"].fields
    assert len(big["sensors"]) * big["lags"][0] == 510 and set(big["weights"]) == {-32768}
    assert {c.fields["shift"][0] for c in CASES if c.name.startswith("ties_")} == set(range(1, 31))
    raw = np.concatenate([c.fields["raw"] for c in CASES])
    assert raw.min() == -32768 and raw.max() == 32767


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_emulation_is_bit_exact(case: Case) -> None:
    got = emulate(case.model(), case.raw())
    f = case.fields
    bad = np.flatnonzero(got.theta_mdeg != np.array(f["theta"]))
    assert bad.size == 0, f"tick {bad[0] + 1}: {got.theta_mdeg[bad[0]]} mdeg, golden {f['theta'][bad[0]]}"
    assert got.warming.tolist() == [bool(v) for v in f["warming"]]
    assert got.saturated.tolist() == [bool(v) for v in f["saturated"]]
    assert got.theta_mdeg.dtype == np.int32


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_hash_is_the_files(case: Case) -> None:
    assert model_hash(case.model()) == case.fields["hash"][0]


def test_windows_give_the_same_values_once_warm() -> None:
    for case in CASES:
        model, raw = case.model(), case.raw()
        lags = model.lags
        if len(raw) < lags:
            continue
        clip = raw[:, list(model.sensors)]
        windows = np.stack([clip[t - lags + 1 : t + 1][::-1].T for t in range(lags - 1, len(raw))])
        got = emulate_windows(model, windows)
        assert got.theta_mdeg.tolist() == case.fields["theta"][lags - 1 :], case.name
        assert got.saturated.tolist() == [bool(v) for v in case.fields["saturated"][lags - 1 :]], case.name


def test_the_spec_pages_hash_examples() -> None:
    # shared/readout_format.md §6: m = 1, L = 2, pouch 3, centre 1000, W = [[1, -2]], bias -5, shift 3
    # serialises to 02 01 02 03 e8 03 01 00 fe ff fb ff ff ff ff ff ff ff 03 and hashes to 0x00E1A0B0
    from pneumarc.train.fixed import canonical_bytes

    worked = FixedModel.of([3], 2, [1000], [[1, -2]], -5, 3)
    assert canonical_bytes(worked).hex(" ") == "02 01 02 03 e8 03 01 00 fe ff fb ff ff ff ff ff ff ff 03"
    assert model_hash(worked) == 0x00E1A0B0
    # "The untrained placeholder ... (all five pouches x 20 lags, centres 2667, all-zero weights, bias 0,
    # shift 16; the golden vectors' default_header case) hashes to 0x76C90017"
    placeholder = FixedModel.of([0, 1, 2, 3, 4], 20, [2667] * 5, [[0] * 20 for _ in range(5)], 0, 16)
    assert model_hash(placeholder) == 0x76C90017
    assert next(c for c in CASES if c.name == "default_header").fields["hash"] == [0x76C90017]
    # the checked-in header (trained on shared/fixtures/): its stated hash is the hash of its numbers
    default = parse_header((REPO / "firmware" / "include" / "readout_weights.h").read_text())
    assert default.hash == model_hash(default.model) and default.trained


def test_a_changed_value_is_caught() -> None:
    """The comparison can fail: one weight off by one changes the θ̂ of a realistic case."""
    case = next(c for c in CASES if c.name == "realistic_5x20")
    f = dict(case.fields)
    f["weights"] = [f["weights"][0] + 1, *f["weights"][1:]]
    changed = Case(case.name, case.kind, f)
    assert not np.array_equal(emulate(changed.model(), changed.raw()).theta_mdeg, np.array(case.fields["theta"]))
    assert model_hash(changed.model()) != case.fields["hash"][0]
