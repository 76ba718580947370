"""Expected values for the AVR readout check (tools/simavr/bench_main.cpp), from readout_ref.py.

Samples and raw ticks are not stored: both sides fill them from the same xorshift32 stream and
fill rule (described in bench_main.cpp and repeated in fill_values/fill_raw below), so only
seeds, modes and the expected outputs go into flash for them. The weights are stored: on AVR a
model's weights are in program memory (readout.h), so the bench cannot make them at run time.
They come from the same fill rule, each distinct array once, plus one pool per value mode for
the random cross-check. The expected outputs come from the Python reference, never from the C
code. Writes a C++ header to stdout; deterministic (no timestamp).

    python3 tools/simavr/gen_bench_vectors.py > build/simavr/bench_vectors.h
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import readout_ref as ref  # noqa: E402

MASK32 = 0xFFFFFFFF


class XorShift32:
    """Marsaglia's xorshift32 (13, 17, 5); the state is the output."""

    def __init__(self, seed: int) -> None:
        assert seed & MASK32, "xorshift32 needs a non-zero seed"
        self.x = seed & MASK32

    def next(self) -> int:
        x = self.x
        x ^= (x << 13) & MASK32
        x ^= x >> 17
        x ^= (x << 5) & MASK32
        self.x = x
        return x


def s16(u: int) -> int:
    return u - 65536 if u >= 32768 else u


# Value modes for weights and kernel samples: element j, fresh PRNG output x (drawn for every
# element whatever the mode).
VALUE_MODES = {
    0: lambda j, x: s16(x >> 16),  # uniform int16
    1: lambda j, x: 32767 if j % 2 == 0 else -32767,  # alternating full scale
    2: lambda j, x: 32767,
    3: lambda j, x: -32767,
    4: lambda j, x: -32768,
    5: lambda j, x: (-32768, -32767, 0, 32767)[x >> 30],  # random extremes
    6: lambda j, x: (x >> 22) - 512,  # small, -512..511
}

# Raw ADC modes: tick t, pouch p, fresh PRNG output x per (t, p), all five pouches every tick.
RAW_MODES = {
    0: lambda t, x: s16(x >> 16),  # uniform int16, half of them negative (clamped)
    1: lambda t, x: 32767 if t % 2 else -32768,  # full scale, alternating every tick
    2: lambda t, x: 2667 + (x >> 19),  # a plausible working range, 2667..10858
    3: lambda t, x: (-32768, -1, 0, 32767)[x >> 30],
}


def fill_values(mode: int, seed: int, n: int) -> list[int]:
    g = XorShift32(seed)
    return [VALUE_MODES[mode](j, g.next()) for j in range(n)]


def fill_raw(mode: int, seed: int, ticks: int) -> list[list[int]]:
    g = XorShift32(seed)
    return [[RAW_MODES[mode](t, g.next()) for _ in range(5)] for t in range(ticks)]


def kernel_expected(rows: int, lags: int, stride: int, w: list[int], dmode: int, dseed: int) -> int:
    d = fill_values(dmode, dseed, rows * stride)
    return ref.dot(
        [w[r * lags : (r + 1) * lags] for r in range(rows)], [d[r * stride : r * stride + lags] for r in range(rows)]
    )


# (rows, lags, stride, wmode, dmode, big): big cases need more RAM for their samples than the
# atmega328p bench has.
KERNEL_CASES = [
    (5, 20, 40, 0, 0, False),
    (5, 20, 40, 1, 1, False),  # alternating +-32767 in step: every product +32767^2
    (5, 20, 40, 1, 2, False),  # alternating against constant: cancels
    (5, 20, 40, 2, 2, False),  # 100 * 32767^2
    (5, 20, 40, 2, 3, False),  # -100 * 32767^2
    (5, 20, 40, 4, 4, False),  # 100 * 2^30, the largest product
    (5, 20, 40, 4, 2, False),
    (5, 20, 40, 5, 5, False),
    (5, 20, 40, 6, 0, False),
    (1, 20, 40, 0, 0, False),
    (3, 20, 40, 0, 5, False),
    (5, 10, 20, 0, 0, False),
    (5, 10, 20, 4, 4, False),
    (1, 1, 1, 4, 4, False),
    (1, 1, 1, 3, 2, False),
    (2, 2, 2, 0, 0, False),
    (2, 3, 130, 0, 0, False),  # the largest row skip, 127 samples
    (4, 5, 9, 5, 0, False),
    (5, 7, 14, 0, 5, False),
    (3, 13, 26, 1, 1, False),
    (5, 13, 26, 4, 4, False),
    (5, 4, 8, 0, 0, False),
    (3, 100, 100, 4, 4, False),  # 300 terms: the biased 40-bit sum wraps, the result must not
    (3, 100, 100, 0, 0, False),
    (5, 102, 102, 4, 4, True),  # 510 terms: 510 * 2^30, the bound of the proof
    (5, 102, 102, 2, 3, True),
    (5, 102, 102, 5, 5, True),
    (5, 102, 102, 0, 0, True),
]

# Readout cases through Readout<L>::update(), L in {10, 20}.
# (name, lags, sensors, centres, wmode, bias, shift, rawmode)
READOUT_CASES = [
    ("5x20 random", 20, [0, 1, 2, 3, 4], None, 0, 123456789012, 20, 0),
    ("5x20 full scale +", 20, [0, 1, 2, 3, 4], [0] * 5, 2, 0, 16, 1),
    ("5x20 full scale, saturating", 20, [0, 1, 2, 3, 4], [32767] * 5, 4, 0, 0, 1),
    ("{2,3,5} plausible", 20, [1, 2, 4], [2667] * 3, 6, 12345, 8, 2),
    ("{1} extremes, bias -2^46+1", 20, [0], None, 0, -(2**46) + 1, 30, 3),
    ("{4} bias saturates", 20, [3], None, 6, 2**46 - 1, 15, 2),
    ("5x20 near INT32_MAX", 20, [0, 1, 2, 3, 4], [0] * 5, 6, (2**31 - 1) * 256 - 30000 * 256, 8, 2),
    ("5x20 near INT32_MIN", 20, [0, 1, 2, 3, 4], [0] * 5, 6, -(2**31) * 256 + 30000 * 256, 8, 2),
    ("{1,5} 10 lags alternating W", 10, [0, 4], None, 1, -777, 12, 0),
    ("5x10 extremes", 10, [0, 1, 2, 3, 4], None, 5, 0, 14, 3),
    ("{1,3,4} 10 lags shift 0", 10, [0, 2, 3], None, 0, 0, 0, 0),
    ("5x10 shift 1 small", 10, [0, 1, 2, 3, 4], [2667] * 5, 6, -1, 1, 2),
]


def round_shift_cases(g: XorShift32) -> list[tuple[int, int, int]]:
    """(y, shift, expected) around every rounding edge for shifts 0..30, |y| < 2^47."""
    cases = []
    for shift in range(31):
        half = 1 << (shift - 1) if shift else 0
        ys = [0, -1, half, -half, half - 1, -half - 1, 2**46 + 2**39 - 1, -(2**46) - 2**39 + 1]
        ys.append(((g.next() << 15) ^ g.next()) % 2**47 - 2**46)  # random, |y| < 2^46
        for y in ys:
            cases.append((y, shift, (y + half) >> shift))  # Python's >> on int is floor division
    return cases


# Random cross-check on AVR: each trial takes its weights from kWeightPool[mode] at a random
# offset, so the pool must hold the largest shape it draws (5 x 20) with room to move.
WEIGHT_POOL_TERMS = 128


class FlashArrays:
    """int16 arrays for flash, each distinct one emitted once (constant modes repeat a lot).

    take() returns the definitions added since the last take(), to be written before their use.
    """

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.names: dict[tuple[int, ...], str] = {}
        self.pending: list[str] = []

    def name(self, values: list[int]) -> str:
        key = tuple(values)
        if key not in self.names:
            self.names[key] = f"{self.prefix}{len(self.names)}"
            self.pending.append(f"const int16_t {self.names[key]}[] PROGMEM = {{{c_int16s(values)}}};")
        return self.names[key]

    def take(self) -> list[str]:
        lines, self.pending = self.pending, []
        return lines


def c_int16s(values: list[int], per_line: int = 16) -> str:
    """Initialiser items, `per_line` to a line when there are more than that."""
    items = [str(v) if v != -32768 else "INT16_MIN" for v in values]
    if len(items) <= per_line:
        return ", ".join(items)
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    return "\n        " + ",\n        ".join(lines) + ",\n    "


def c_int64(v: int) -> str:
    if v == -(2**63):
        return "INT64_MIN"
    return f"{v}LL" if v >= 0 else f"({v}LL)"


def main() -> None:
    seed = XorShift32(0x2026_1214)
    out = [
        "// Generated by tools/simavr/gen_bench_vectors.py from the Python reference readout_ref.py; do not edit.",
        "#pragma once",
        "",
        "#include <avr/pgmspace.h>",
        "#include <stdint.h>",
        "",
        "struct KernelCase {",
        "  uint8_t rows, lags, stride, wMode, dMode;",
        "  const int16_t* weights;  // in flash, rows * lags",
        "  uint32_t dSeed;",
        "  int64_t expected;",
        "};",
        "",
        "struct ReadoutCase {",
        "  const char* name;  // in flash",
        "  uint8_t lags, sensorCount, sensors[5];",
        "  int16_t centres[5];",
        "  const int16_t* weights;  // in flash, sensorCount * lags",
        "  int64_t bias;",
        "  uint8_t shift, rawMode;",
        "  uint32_t rawSeed;",
        "  uint8_t ticks;",
        "  uint16_t first;  // index of tick 1 in kReadoutTheta / kReadoutFlags",
        "};",
        "",
    ]
    flash = FlashArrays("kWeights")  # the big cases' arrays exist only on the atmega2560
    big_flash = FlashArrays("kBigWeights")
    for big in (False, True):
        rows_out = []
        for rows, lags, stride, wmode, dmode, is_big in KERNEL_CASES:
            if is_big != big:
                continue
            wseed, dseed = seed.next(), seed.next()
            w = fill_values(wmode, wseed, rows * lags)
            e = kernel_expected(rows, lags, stride, w, dmode, dseed)
            rows_out.append(
                f"    {{{rows}, {lags}, {stride}, {wmode}, {dmode}, {(big_flash if big else flash).name(w)}, "
                f"0x{dseed:08X}u, {c_int64(e)}}},"
            )
        name = "kBigKernelCases" if big else "kKernelCases"
        if big:
            out.append("#if PNEUMARC_BENCH_BIG  // needs more RAM than the atmega328p has")
        out += (big_flash if big else flash).take()
        out.append(f"const KernelCase {name}[] PROGMEM = {{")
        out += rows_out
        out.append("};")
        if big:
            out.append("#endif")
        out.append("")

    out.append("struct RoundCase {")
    out.append("  int64_t y;")
    out.append("  uint8_t shift;")
    out.append("  int64_t expected;  // floor((y + 2^(shift-1)) / 2^shift), unsaturated")
    out.append("};")
    out.append("const RoundCase kRoundCases[] PROGMEM = {")
    for y, shift, q in round_shift_cases(seed):
        out.append(f"    {{{c_int64(y)}, {shift}, {c_int64(q)}}},")
    out.append("};")
    out.append("")

    names, cases, thetas, flags = [], [], [], []
    for n, (name, lags, sensors, centres, wmode, bias, shift, rawmode) in enumerate(READOUT_CASES):
        m = len(sensors)
        if centres is None:
            centres = [seed.next() >> 17 for _ in range(m)]  # 0..32767
        wseed, rawseed = seed.next(), seed.next()
        ticks = 2 * lags + 5
        w = fill_values(wmode, wseed, m * lags)
        weights = [w[i * lags : (i + 1) * lags] for i in range(m)]
        results = ref.run(sensors, lags, centres, weights, bias, shift, fill_raw(rawmode, rawseed, ticks))
        first = len(thetas)
        for theta, warming, saturated in results:
            thetas.append(theta)
            flags.append((1 if warming else 0) | (2 if saturated else 0))
        names.append(f'const char kReadoutName{n}[] PROGMEM = "{name}";')
        pad = lambda xs: ", ".join(str(v) for v in list(xs) + [0] * (5 - len(xs)))  # noqa: E731
        cases.append(
            f"    {{kReadoutName{n}, {lags}, {m}, {{{pad(sensors)}}}, {{{pad(centres)}}}, {flash.name(w)}, "
            f"{c_int64(bias)}, {shift}, {rawmode}, 0x{rawseed:08X}u, {ticks}, {first}}},"
        )
    out += names
    out += flash.take()
    out.append("const ReadoutCase kReadoutCases[] PROGMEM = {")
    out += cases
    out.append("};")
    out.append("const int32_t kReadoutTheta[] PROGMEM = {")
    for i in range(0, len(thetas), 8):
        out.append(
            "    " + ", ".join(f"{t}L" if t != -(2**31) else "(-2147483647L - 1)" for t in thetas[i : i + 8]) + ","
        )
    out.append("};")
    out.append("const uint8_t kReadoutFlags[] PROGMEM = {  // bit 0 warming, bit 1 saturated")
    for i in range(0, len(flags), 24):
        out.append("    " + ", ".join(str(f) for f in flags[i : i + 24]) + ",")
    out.append("};")
    out.append("")

    out.append(f"constexpr uint16_t kWeightPoolTerms = {WEIGHT_POOL_TERMS};")
    out.append(f"const int16_t kWeightPool[{len(VALUE_MODES)}][kWeightPoolTerms] PROGMEM = {{  // [value mode][j]")
    for mode in sorted(VALUE_MODES):
        out.append(f"    {{{c_int16s(fill_values(mode, seed.next(), WEIGHT_POOL_TERMS))}}},")
    out.append("};")
    sys.stdout.write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
