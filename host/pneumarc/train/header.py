"""``firmware/include/readout_weights.h`` from a trained readout, and back (``shared/readout_format.md`` §5).

:func:`generate_header` writes it; :func:`parse_header` reads any header's numbers back (the hand-written
default included); :func:`check_header` compares one on disk with what a model generates, byte for byte.
"""

from __future__ import annotations

import os
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

from pneumarc.errors import PneumaError
from pneumarc.train.fixed import FORMAT_VERSION, FixedModel, model_hash
from pneumarc.train.input_range import InputRange, header_constants, header_define, header_lines, parse_header_range
from pneumarc.train.pipeline import TrainedReadout

WIDTH = 120  # .clang-format's column limit


def _comment(text: str, indent: str = "") -> list[str]:
    """``text`` as ``//`` lines within WIDTH columns (continuation lines indented by ``indent``)."""
    lines = textwrap.wrap(
        text, width=WIDTH - 3, subsequent_indent=indent, break_on_hyphens=False, break_long_words=False
    )
    return ["// " + line for line in lines]


def _g(x: float | None, digits: int = 6) -> str:
    return "n/a" if x is None else f"{x:.{digits}g}"


def _assert_chain(terms: list[str], message: str) -> str:
    """``static_assert(a && b && ..., "message");`` laid out as clang-format lays it out."""
    lines, line = [], "static_assert(" + terms[0]
    for term in terms[1:]:
        if len(line) + len(" && " + term) + 1 > WIDTH:  # + 1: the "&&" stays at the end of the line
            lines.append(line + " &&")
            line = " " * 18 + term
        else:
            line += " && " + term
    if not lines and len(line) + len(f', "{message}");') <= WIDTH:
        return line + f', "{message}");'
    return "\n".join([*lines, line + ",", " " * 14 + f'"{message}");'])


def _weight_rows(model: FixedModel) -> str:
    out = []
    for row in model.weights:
        cells = [str(v) for v in row]
        lines, line = [], "    {"
        for j, cell in enumerate(cells):
            piece = cell + ("," if j < len(cells) - 1 else "},")
            if len(line) + len(piece) + 1 > WIDTH and line.strip() != "{":
                lines.append(line.rstrip())
                line = "     "
            line += piece + " "
        lines.append(line.rstrip())
        out.extend(lines)
    return "\n".join(out)


def _metadata(readout: TrainedReadout) -> list[str]:
    fm, q, met = readout.float_model, readout.quantised, readout.metrics
    assert q is not None
    pouches = ", ".join(f"P{s + 1}" for s in fm.sensors)
    indices = ", ".join(str(s) for s in fm.sensors)
    lines = ["// Training metadata:"]
    for t in readout.trials:
        sha = f", sha256 {t['sha256'][:16]}" if t.get("sha256") else ""
        lines += _comment(f"  trial:    {t['name']} ({t['rows']} rows{sha})", " " * 12)
    unit = "raw ADC counts, clamped to 0..32767" if fm.input == "counts" else f"pressures (psi), {q.counts_per}"
    lines += [f"//   sensors:  {pouches} (indices {indices}), n_tau = {fm.lags} lags at 100 Hz"]
    lines += _comment(f"  input:    {unit}", " " * 12)
    lines += [
        f"//   fit:      ridge, alpha = {fm.alpha!r}, on standardised features, bias fitted (scikit-learn)",
        f"//   split:    {readout.config.get('margin_s', 10.0):g} s discarded at each end of every trial, "
        "then chronological 70/30 per trial",
        f"//   samples:  {met['samples_train']} train, {met['samples_test']} test",
        f"//   NMSE:     train {_g(met['nmse_train'])}, test {_g(met['nmse_test_float'])} (float), "
        f"test {_g(met['nmse_test_fixed'])} (this fixed-point model)",
    ]
    if met.get("max_abs_delta_deg") is not None:
        lines.append(
            f"//   fixed vs float on the test set: max |dtheta| = {met['max_abs_delta_deg']:.4f} deg, "
            f"NMSE {100 * met['nmse_rel_increase']:+.4f} %, {met['saturated_test_samples']} saturated"
        )
        if met.get("input_rounding_max_deg") is not None:
            lines += _comment(
                f"  (both on the counts the firmware reads; the trials' psi differ from those counts' "
                f"psi by their own rounding, which moves the float model by up to "
                f"{met['input_rounding_max_deg']:.4f} deg)",
                " " * 4,
            )
    else:
        lines.append("//   fixed vs float: not evaluated (quantised without the trials at hand)")
    lines += _comment(
        f"  quantised: {q.scheme} rounding (shared/readout_format.md §4), shift {q.model.shift} "
        f"(weights would fit up to {q.shift_limit_weights}), largest |W| = {q.max_abs_weight}, "
        f"{q.weights_saturated} weights clamped, {q.centres_clamped} centres clamped",
        " " * 4,
    )
    lines += ["//   no overflow for any input the ADCs can produce (shared/readout_format.md §2):"]
    for line in q.proof.lines():
        lines += _comment("    " + line, " " * 6)
    return lines


def targets_missed(readout: TrainedReadout) -> str | None:
    """What the fixed-point model misses of its accuracy targets (one line), or None when it meets
    them or they were not evaluated."""
    met = readout.metrics
    if (met.get("targets") or {}).get("met") is not False:
        return None
    tg = met["targets"]
    return (
        f"the fixed-point model misses its targets: max |dtheta| {met['max_abs_delta_deg']:.4f} deg (target "
        f"{tg['max_abs_delta_deg']}), NMSE {100 * met['nmse_rel_increase']:+.4f} % (target "
        f"+{100 * tg['rel_nmse_increase']:g} %)"
    )


def generate_header(readout: TrainedReadout, accept_missed_targets: bool = False) -> str:
    """The text of ``readout_weights.h`` for ``readout`` (which must have a fixed-point model).
    PneumaError when it misses its accuracy targets, unless ``accept_missed_targets`` (the banner
    then says so).

    The header is that of ``shared/readout_format.md`` §5: a banner with the
    command that trains the model, the training metadata and the overflow proof as comments, no
    timestamp (the same model gives the same bytes), ``#define PNEUMARC_WEIGHTS_FORMAT 2`` (which
    ``readout.cpp`` checks with ``#error``), the constants, and ``static_assert``s on every
    dimension and range. ``kReadoutWeightsHash`` is :func:`pneumarc.train.fixed.model_hash`, the
    hash the firmware checks at start-up and reports in its info frame.
    """
    q = readout.quantised
    if q is None:
        raise PneumaError(f"no header: {readout.fixed_unavailable or 'the model was not quantised'}")
    missed = targets_missed(readout)
    if missed and not accept_missed_targets:
        raise PneumaError(f"no header: {missed} (--accept-missed-targets writes it anyway)")
    warning = (
        ["//", *_comment(f"WARNING: TARGETS MISSED, accepted with --accept-missed-targets: {missed}.")]
        if missed
        else []
    )
    accept = " --accept-missed-targets" if missed else ""
    banner = "\n".join(
        [
            f"// Readout weights, format v{FORMAT_VERSION} (shared/readout_format.md).",
            "//",
            *_comment(
                f"GENERATED by `{readout.command}{accept}`. Do not edit: regenerate with that command (from the "
                "directory it names the trials from), or with `host export DIR/model.json` from the model it "
                "saved; `--check` compares a header with what the command generates."
            ),
            *warning,
            "//",
            *_comment(
                "A trained readout: the paper's fixed estimator pipeline (tapped delay, standardisation, ridge) "
                "folded into the firmware's integers (shared/readout_format.md §4):"
            ),
            "//   theta-hat [mdeg] = (bias + sum_i sum_k W[i][k] * d_i(t - k) + 2^(shift - 1)) >> shift,",
            "//   d_i = clamp(count of pouch kReadoutSensors[i], 0, 32767) - kReadoutCentreCounts[i]",
            "//",
            *_metadata(readout),
            *header_lines(readout.input_range, readout.trials, _comment),
        ]
    )
    return render_header(q.model, banner, trained=True, input_range=readout.input_range)


def render_header(m: FixedModel, banner: str, trained: bool, input_range: InputRange | None = None) -> str:
    """A ``readout_weights.h`` of ``m`` under ``banner`` (its ``//`` lines): the constants, and the
    ``static_assert``s that check them. ``host train`` gives a trained model and its metadata;
    ``tools/sim_testweights.py`` gives test weights (``trained=False``) and says so."""
    n = m.m
    ascending = [f"kReadoutSensors[{i}] < kReadoutSensors[{i + 1}]" for i in range(n - 1)]
    sensors_ok = _assert_chain(
        [*ascending, f"kReadoutSensors[{n - 1}] <= 4"], "pouch indices 0..4, ascending, no repeats"
    )
    centres_ok = _assert_chain([f"kReadoutCentreCounts[{i}] >= 0" for i in range(n)], "centres 0..32767 counts")
    return f"""\
{banner}
#pragma once

#include <stdint.h>

#define PNEUMARC_WEIGHTS_FORMAT {FORMAT_VERSION}
{header_define(input_range)}
namespace pneumarc {{

constexpr bool kReadoutTrained = {"true" if trained else "false"};
constexpr uint8_t kReadoutSensorCount = {n};
constexpr uint8_t kReadoutLags = {m.lags};
constexpr uint8_t kReadoutSensors[kReadoutSensorCount] = {{{", ".join(map(str, m.sensors))}}};
constexpr int16_t kReadoutCentreCounts[kReadoutSensorCount] = {{{", ".join(map(str, m.centres))}}};
// kReadoutWeights[i][k] multiplies the centred sample of sensor kReadoutSensors[i] from k ticks ago.
// clang-format off
constexpr int16_t kReadoutWeights[kReadoutSensorCount][kReadoutLags] = {{
{_weight_rows(m)}
}};
// clang-format on
constexpr int64_t kReadoutBias = {m.bias};  // units of 2^-kReadoutShift millidegrees
constexpr uint8_t kReadoutShift = {m.shift};
// CRC-32/ISO-HDLC (zlib.crc32) of the canonical serialisation (shared/readout_format.md).
constexpr uint32_t kReadoutWeightsHash = 0x{model_hash(m):08X}u;
{header_constants(input_range)}
static_assert(kReadoutSensorCount >= 1 && kReadoutSensorCount <= 5, "1..5 sensors");
static_assert(kReadoutLags >= 1 && kReadoutLags <= 102, "1..102 lags");
static_assert(kReadoutSensorCount * kReadoutLags <= 511, "m * n_tau <= 511 terms (accumulator proof)");
static_assert(sizeof(kReadoutSensors) == kReadoutSensorCount, "one pouch index per sensor");
static_assert(sizeof(kReadoutCentreCounts) == 2 * kReadoutSensorCount, "one centre per sensor");
static_assert(sizeof(kReadoutWeights) == 2 * kReadoutSensorCount * kReadoutLags, "m x n_tau weights");
static_assert(kReadoutSensorCount == {n} && kReadoutLags == {m.lags}, "the shape this header was generated for");
{sensors_ok}
{centres_ok}
static_assert(kReadoutBias > -(static_cast<int64_t>(1) << 46) && kReadoutBias < (static_cast<int64_t>(1) << 46),
              "|bias| < 2^46");
static_assert(kReadoutShift <= 30, "shift 0..30");

}}  // namespace pneumarc
"""


@dataclass(frozen=True)
class ParsedHeader:
    """A weights header's numbers, read back from its text."""

    format_version: int
    trained: bool
    model: FixedModel
    hash: int
    input_range: InputRange | None = None  # the training range (§8), None when the header has none
    provenance: tuple[str, ...] = ()  # the banner's `from:` lines: the trials it was trained on


def parse_header(text: str, source: str = "header") -> ParsedHeader:
    """Reads the constants of a weights header. PneumaError for a header of another format
    version (made for an incompatible firmware), a missing constant, or a stated hash that is not
    the hash of its numbers."""
    fmt = re.search(r"^\s*#\s*define\s+PNEUMARC_WEIGHTS_FORMAT\s+(\S+)", text, re.M)
    if fmt is None:
        raise PneumaError(f"{source}: no `#define PNEUMARC_WEIGHTS_FORMAT`: not a readout weights header")
    try:
        version = int(fmt[1], 0)
    except ValueError:
        raise PneumaError(f"{source}: weights format {fmt[1]!r} is not a number") from None
    if version != FORMAT_VERSION:
        raise PneumaError(
            f"{source}: weights format {version}, made for an incompatible firmware: this host and "
            f"firmware use format {FORMAT_VERSION} (shared/readout_format.md)"
        )
    code = re.sub(r"//[^\n]*", "", text)

    def scalar(name: str) -> str:
        found = re.search(rf"\b{name}\s*=\s*([^;]+);", code)
        if found is None:
            raise PneumaError(f"{source}: no {name}")
        return found[1].strip()

    def integer(name: str) -> int:
        value = scalar(name)
        try:
            return int(value.rstrip("uUlL"), 0)
        except ValueError:
            raise PneumaError(f"{source}: {name} = {value!r} is not an integer literal") from None

    def array(name: str) -> list[int]:
        found = re.search(rf"\b{name}\s*\[[^=]*\]\s*=\s*\{{(.*?)\}}\s*;", code, re.S)
        if found is None:
            raise PneumaError(f"{source}: no {name}")
        return [int(v) for v in re.findall(r"-?\d+", found[1])]

    sensors, lags = array("kReadoutSensors"), integer("kReadoutLags")
    if integer("kReadoutSensorCount") != len(sensors):
        raise PneumaError(f"{source}: kReadoutSensorCount is not the number of kReadoutSensors")
    weights = array("kReadoutWeights")
    if len(weights) != len(sensors) * lags:
        raise PneumaError(
            f"{source}: expected {len(sensors) * lags} weights ({len(sensors)} sensors x {lags} "
            f"lags), found {len(weights)}"
        )
    model = FixedModel.of(
        sensors,
        lags,
        array("kReadoutCentreCounts"),
        [weights[i * lags : (i + 1) * lags] for i in range(len(sensors))],
        integer("kReadoutBias"),
        integer("kReadoutShift"),
    )
    stated = integer("kReadoutWeightsHash")
    if stated != model.hash:
        raise PneumaError(
            f"{source}: kReadoutWeightsHash is 0x{stated:08X} but its numbers hash to "
            f"0x{model.hash:08X}: the firmware would refuse it"
        )
    input_range, provenance = parse_header_range(text, code, model.sensors, source)
    return ParsedHeader(version, scalar("kReadoutTrained") == "true", model, stated, input_range, tuple(provenance))


def check_header(path: str | os.PathLike[str], expected: str) -> str | None:
    """None when the file at ``path`` is ``expected`` byte for byte, else what differs (one line).
    A header of another format version raises PneumaError (see :func:`parse_header`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise PneumaError(f"{p}: cannot read it ({e.strerror})") from None
    if text == expected:
        return None
    parsed = parse_header(text, str(p))
    ours = parse_header(expected, "generated")
    old, new = text.splitlines(), expected.splitlines()
    line = next((i for i, (a, b) in enumerate(zip(old, new, strict=False)) if a != b), min(len(old), len(new)))
    what = (
        "the same numbers, other comments"
        if parsed.model == ours.model
        else f"other numbers (hash 0x{parsed.hash:08X}, generated 0x{ours.hash:08X})"
    )
    if parsed.model == ours.model and parsed.input_range != ours.input_range:
        what = "the same weights, another training range (shared/readout_format.md §8)"
    return f"{p} is not what the command generates: {what}; first difference on line {line + 1}"
