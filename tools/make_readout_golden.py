#!/usr/bin/env python3
"""Golden vectors of the integer readout (weights format v2): shared/golden/readout_vectors.tsv.

    python3 tools/make_readout_golden.py            # write the file
    python3 tools/make_readout_golden.py --check    # exit 1 if the checked-in file is not what this writes

Each case is a model (sensors, lags, centres, int16 weights, bias, shift) and a run of raw
ADS1115 counts from a reset on; the expected θ̂ (mdeg), ``warming`` and ``saturated`` after every
tick and the model's hash come from tools/simavr/readout_ref.py, the plain-Python-integer
reference written from shared/readout_format.md (the one the simavr suite checks the AVR kernel
against), so they depend on neither the firmware's C++ nor the host's numpy emulation. Both of
those read this file: tests/firmware/test_readout_golden (googletest, through the firmware's
Readout<L>) and tests/host/test_readout_golden.py (pneumarc.train.emulate); both must agree with
it to the last bit.

The cases (all numbers from a fixed-seed splitmix64, so the file is the same on every machine):

- ``spec``: the worked example of shared/readout_format.md §6 and the untrained default header;
- ``random``: any int16 weights and counts, any centre, |bias| < 2^46, any shift, on every lag
  count the firmware test instantiates (LAG_COUNTS), up to the largest shape, 5 x 102;
- ``realistic``: weights, counts and shifts of the size a trained model has (no saturation);
- ``adversarial``: the extremes of the no-overflow proof (510 products of -32768 · ∓32767 in
  both directions), alternating full-scale signs, |bias| = 2^46 - 1, rounding ties at every
  shift, θ̂ one step either side of the int32 limits, the clamp of negative and full-scale
  counts, and a run shorter than its lags (warming throughout).

Line format (tab-separated): name, kind, then ``key=v,v,...`` fields separated by spaces:
``sensors`` ``lags`` ``centres`` ``weights`` (m·L, sensor-major, lag 0 first) ``bias`` ``shift``
``hash`` (decimal) ``raw`` (T·5, tick-major, by pouch) ``theta`` ``warming`` ``saturated`` (T each).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "shared" / "golden" / "readout_vectors.tsv"
COMMAND = "python3 tools/make_readout_golden.py"
LAG_COUNTS = (1, 2, 3, 7, 20, 40, 64, 102)  # tests/firmware/test_readout_golden instantiates Readout<L> for these

_spec = importlib.util.spec_from_file_location("readout_ref", REPO / "tools" / "simavr" / "readout_ref.py")
assert _spec is not None and _spec.loader is not None
ref = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ref)

MASK64 = (1 << 64) - 1


class SplitMix64:
    """Sebastiano Vigna's splitmix64: the same integers on every platform and Python."""

    def __init__(self, seed: int) -> None:
        self.state = seed & MASK64

    def next(self) -> int:
        self.state = (self.state + 0x9E3779B97F4A7C15) & MASK64
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
        return z ^ (z >> 31)

    def int(self, lo: int, hi: int) -> int:
        """Uniform in lo..hi inclusive (the modulo bias of 2^64 is irrelevant here)."""
        return lo + self.next() % (hi - lo + 1)

    def subset(self, m: int) -> list[int]:
        pool = list(range(5))
        for i in range(4, 0, -1):  # Fisher-Yates
            j = self.int(0, i)
            pool[i], pool[j] = pool[j], pool[i]
        return sorted(pool[:m])


class Case:
    def __init__(
        self,
        name: str,
        kind: str,
        sensors: list[int],
        lags: int,
        centres: list[int],
        weights: list[list[int]],
        bias: int,
        shift: int,
        raw: list[list[int]],
    ) -> None:
        assert lags in LAG_COUNTS, f"{name}: the firmware test instantiates Readout<L> for L in {LAG_COUNTS}"
        assert len(centres) == len(sensors) and all(len(w) == lags for w in weights) and len(weights) == len(sensors)
        assert all(-(1 << 15) <= w < (1 << 15) for row in weights for w in row)
        assert all(0 <= c <= 32767 for c in centres) and -(1 << 46) < bias < (1 << 46) and 0 <= shift <= 30
        assert all(len(t) == 5 and all(-(1 << 15) <= v < (1 << 15) for v in t) for t in raw)
        self.name, self.kind, self.sensors, self.lags = name, kind, sensors, lags
        self.centres, self.weights, self.bias, self.shift, self.raw = centres, weights, bias, shift, raw

    def line(self) -> str:
        out = ref.run(self.sensors, self.lags, self.centres, self.weights, self.bias, self.shift, self.raw)
        h = ref.model_hash(self.sensors, self.lags, self.centres, self.weights, self.bias, self.shift)

        def j(values) -> str:
            return ",".join(str(int(v)) for v in values)

        fields = [
            f"sensors={j(self.sensors)}",
            f"lags={self.lags}",
            f"centres={j(self.centres)}",
            f"weights={j(w for row in self.weights for w in row)}",
            f"bias={self.bias}",
            f"shift={self.shift}",
            f"hash={h}",
            f"raw={j(v for t in self.raw for v in t)}",
            f"theta={j(t for t, _, _ in out)}",
            f"warming={j(w for _, w, _ in out)}",
            f"saturated={j(s for _, _, s in out)}",
        ]
        return f"{self.name}\t{self.kind}\t{' '.join(fields)}"


def spec_cases(g: SplitMix64) -> list[Case]:
    ticks = [[g.int(0, 32767) for _ in range(5)] for _ in range(8)]
    for t, v in zip(ticks, (1000, 1010, 990, -5, 32767, 0, 1003, 997), strict=True):
        t[3] = v
    default = Case(
        "default_header",
        "spec",
        [0, 1, 2, 3, 4],
        20,
        [2667] * 5,
        [[0] * 20 for _ in range(5)],
        0,
        16,
        [[g.int(-100, 32767) for _ in range(5)] for _ in range(45)],
    )
    return [Case("worked_example", "spec", [3], 2, [1000], [[1, -2]], -5, 3, ticks), default]


def random_cases(g: SplitMix64) -> list[Case]:
    out = []
    shapes = [
        (1, 1),
        (2, 1),
        (5, 1),
        (1, 2),
        (3, 2),
        (2, 3),
        (4, 3),
        (5, 7),
        (1, 20),
        (3, 20),
        (5, 20),
        (4, 40),
        (2, 64),
        (5, 64),
        (1, 102),
        (5, 102),
    ]
    for n, (m, lags) in enumerate(shapes):
        sensors = g.subset(m)
        centres = [g.int(0, 32767) for _ in sensors]
        weights = [[g.int(-32768, 32767) for _ in range(lags)] for _ in sensors]
        bias = g.int(-(1 << 46) + 1, (1 << 46) - 1)
        shift = g.int(0, 30) if n % 3 else g.int(24, 30)  # a third at large shifts: fewer saturated ticks
        raw = [[g.int(-32768, 32767) for _ in range(5)] for _ in range(2 * lags + 13)]
        out.append(Case(f"random_{m}x{lags}", "random", sensors, lags, centres, weights, bias, shift, raw))
    return out


def realistic_cases(g: SplitMix64) -> list[Case]:
    out = []
    for m, lags, shift in [(5, 20, 12), (3, 20, 14), (2, 20, 16), (5, 40, 11), (1, 7, 18), (5, 102, 9)]:
        sensors = g.subset(m)
        centres = [g.int(2600, 6000) for _ in sensors]
        weights = [[g.int(-6000, 6000) for _ in range(lags)] for _ in sensors]
        bias = g.int(-20_000, 40_000) * (1 << shift) + g.int(0, (1 << shift) - 1)
        raw = []
        level = [g.int(3000, 5000) for _ in range(5)]
        for _ in range(3 * lags + 20):
            level = [min(32767, max(-40, v + g.int(-60, 60))) for v in level]  # a slow random walk
            raw.append(list(level))
        out.append(Case(f"realistic_{m}x{lags}", "realistic", sensors, lags, centres, weights, bias, shift, raw))
    return out


def adversarial_cases(g: SplitMix64) -> list[Case]:
    all5 = [0, 1, 2, 3, 4]
    lo, hi = -32768, 32767
    out = [
        # |acc| at the proof's extreme: 510 · 32768 · 32767 = 547,608,330,240 < 2^39, both signs
        Case(
            "acc_max_positive_510",
            "adversarial",
            all5,
            102,
            [32767] * 5,
            [[lo] * 102 for _ in all5],
            0,
            30,
            [[lo] * 5 for _ in range(110)] + [[-1] * 5, [0] * 5, [hi] * 5],
        ),
        Case(
            "acc_max_negative_510",
            "adversarial",
            all5,
            102,
            [0] * 5,
            [[lo] * 102 for _ in all5],
            0,
            30,
            [[hi] * 5 for _ in range(110)] + [[0] * 5],
        ),
        Case(
            "acc_max_with_bias_limit",
            "adversarial",
            all5,
            102,
            [32767] * 5,
            [[lo] * 102 for _ in all5],
            (1 << 46) - 1,
            0,
            [[lo] * 5 for _ in range(104)],
        ),
        Case(
            "acc_min_with_bias_limit",
            "adversarial",
            all5,
            102,
            [0] * 5,
            [[lo] * 102 for _ in all5],
            -(1 << 46) + 1,
            30,
            [[hi] * 5 for _ in range(104)],
        ),
        Case(
            "alternating_full_scale",
            "adversarial",
            all5,
            20,
            [16384, 0, 32767, 16383, 1],
            [[hi if (i + k) % 2 else lo for k in range(20)] for i in range(5)],
            -(1 << 45),
            24,
            [[hi if (t + p) % 2 else lo for p in range(5)] for t in range(45)],
        ),
        Case(
            "clamp_negative_and_full_scale",
            "adversarial",
            [0, 2, 4],
            3,
            [0, 32767, 2667],
            [[1, 2, 3], [-1, -2, -3], [7, 0, -7]],
            0,
            0,
            [[v] * 5 for v in (-32768, -1, 0, 1, 2666, 2667, 2668, 32766, 32767, -5, 32767, -32768)],
        ),
        Case(
            "warming_only",
            "adversarial",
            [1, 3],
            20,
            [100, 200],
            [[g.int(-500, 500) for _ in range(20)]] * 2,
            77,
            2,
            [[g.int(0, 1000) for _ in range(5)] for _ in range(12)],
        ),
    ]
    # rounding ties (y = odd multiple of 2^(shift-1)) and their neighbours, at every shift: with W = [[1]]
    # and centre 16384, d = raw - 16384 and y = d + bias; bias = -3 · 2^(shift-1) puts y = -1.5 · 2^shift
    # at d = 0 (-> -1: half up), and d = ±1 either side; d = 2^shift and 2 · 2^shift give -0.5 and +0.5.
    for shift in range(1, 31):
        half = 1 << (shift - 1)
        ds = [0, 1, -1, 2, -2]
        if shift <= 12:  # raw stays <= 32767
            ds += [1 << shift, (1 << shift) + 1, 2 << shift, (2 << shift) - 1]
        raw = [[16384 + d] * 5 for d in ds]
        out.append(Case(f"ties_shift_{shift}", "adversarial", [2], 1, [16384], [[1]], -3 * half, shift, raw))
    # θ̂ one step either side of the int32 limits, at shift 0 and shift 4
    top, bottom = (1 << 31) - 1, -(1 << 31)
    out += [
        Case("int32_max_edge_shift0", "adversarial", [0], 1, [0], [[hi]], top - hi, 0, [[v] * 5 for v in (0, 1, 2, 3)]),
        Case(
            "int32_min_edge_shift0", "adversarial", [4], 1, [0], [[lo]], bottom - lo, 0, [[v] * 5 for v in (0, 1, 2, 3)]
        ),
        # shift 4: theta = (y + 8) >> 4; y = 16·(2^31 - 1) - 8 + 16·d' ... bias chosen so raw 1 lands on top exactly
        Case(
            "int32_max_edge_shift4",
            "adversarial",
            [1],
            1,
            [0],
            [[16]],
            16 * top - 8 - 16,
            4,
            [[v] * 5 for v in (0, 1, 2)],
        ),
        Case(
            "int32_min_edge_shift4",
            "adversarial",
            [3],
            1,
            [0],
            [[-16]],
            16 * bottom - 8 + 16,
            4,
            [[v] * 5 for v in (0, 1, 2)],
        ),
    ]
    return out


def render() -> tuple[str, int]:
    g = SplitMix64(0x5EED_0E4D_0B17_0001)
    cases = spec_cases(g) + random_cases(g) + realistic_cases(g) + adversarial_cases(g)
    names = [c.name for c in cases]
    assert len(set(names)) == len(names)
    head = [
        f"# Golden vectors of the integer readout, weights format v{ref.FORMAT_VERSION} (shared/readout_format.md).",
        f"# GENERATED by `{COMMAND}` from tools/simavr/readout_ref.py (plain Python integers); do not edit.",
        "# Read by tests/firmware/test_readout_golden (the firmware's Readout<L>) and",
        "# tests/host/test_readout_golden.py (pneumarc.train.emulate): both must reproduce every value.",
        "# name<TAB>kind<TAB>key=v,v,... fields separated by spaces: sensors lags centres weights (m*L,",
        "# sensor-major, lag 0 first) bias shift hash (decimal) raw (T*5, tick-major, by pouch) theta (mdeg)",
        "# warming saturated (T each)",
        f"# lag counts used: {','.join(map(str, LAG_COUNTS))}",
    ]
    return "\n".join(head + [c.line() for c in cases]) + "\n", len(cases)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="compare the checked-in file, write nothing")
    args = parser.parse_args(argv)
    text, count = render()
    shown = OUT.relative_to(REPO)
    if args.check:
        if not OUT.is_file() or OUT.read_text() != text:
            print(f"{shown} is not what `{COMMAND}` writes", file=sys.stderr)
            return 1
        return 0
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text)
    print(f"wrote {shown} ({count} cases)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
