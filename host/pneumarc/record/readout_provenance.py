"""Which readout a board runs, and what it was trained on: its weights hash looked up in local headers.

The firmware reports only its ``weights_hash``; the headers ``host train`` writes carry their
training range and trials (``shared/readout_format.md`` §8). ``host info``, ``host monitor`` and
``host record`` look the hash up here (:func:`find_readout`). A header of a psi model names the
calibration it was quantised through (:func:`header_calibration`), which is compared with the board's
record (:func:`calibration_notes`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pneumarc import paths
from pneumarc.errors import PneumaError
from pneumarc.train.input_range import InputRange

HEADERS = (
    "build/flash/sim-native/include/readout_weights.h",
    "build/flash/sim-avr/include/readout_weights.h",
    "firmware/include/readout_weights.h",
    "build/flash/previous_readout_weights.h",
)
"""Where a board's header is looked for, relative to the project, first match wins: the virtual
rigs' builds, the project's header (the default, and what a real board was last flashed with),
and the header a real-board flash replaced; ``host flash`` leaves what it flashed in one of them."""
HEADERS_ENV = "PNEUMARC_HEADERS"
"""More places to look first (``os.pathsep``-separated): a header, or a folder of ``host train --out``
folders (``DIR/readout_weights.h`` and ``DIR/*/readout_weights.h``), e.g. the lab's models folder."""


@dataclass(frozen=True)
class QuantisedWith:
    """The counts -> psi calibration a psi model's header was quantised through, as its banner
    names it: a board record (its serial and CRC), the nominal one because a board had no valid
    record (``board_status``), or another (the nominal one, a trial's: neither is set)."""

    source: str
    serial: int | None = None
    crc: int | None = None
    board_status: str | None = None  # "missing", "corrupt", ...: the record the board had then


_BANNER_CAL = re.compile(r"pressures \(psi\), psi through calibration: (.+?)(?: fit: |$)")
_RECORD = re.compile(r"^board record serial (\d+), .*?crc 0x([0-9A-Fa-f]{4})\b")
_FALLBACK = re.compile(r"^nominal: board record (\w+)")


def header_calibration(text: str) -> QuantisedWith | None:
    """The calibration a header's banner says its psi model was quantised through (``input:``
    line, ``shared/readout_format.md`` §5); None for a counts model or a header that names none."""
    banner = " ".join(line[2:].strip() for line in text.splitlines() if line.startswith("//"))
    found = _BANNER_CAL.search(" ".join(banner.split()))
    if found is None:
        return None
    source = found[1].strip()
    record = _RECORD.match(source)
    if record:
        return QuantisedWith(source, int(record[1]), int(record[2], 16), "valid")
    fallback = _FALLBACK.match(source)
    return QuantisedWith(source, board_status=fallback[1] if fallback else None)


def calibration_notes(quantised_with: QuantisedWith | None, info: Mapping[str, Any]) -> list[str]:
    """Lines on the calibration a psi readout was quantised through, beside the board's record
    now (``info``'s ``calibration_*`` fields): a WARNING when the record it was quantised with
    is no longer the board's, or the nominal fallback was used and the board has a record now."""
    if quantised_with is None:
        return []
    q = quantised_with
    lines = [f"readout quantised for psi through: {q.source}"]
    if "calibration_status" not in info or q.board_status is None:
        return lines
    from pneumarc.device import calibration_status_name

    status = calibration_status_name(int(info["calibration_status"]))
    now = (
        f"board record serial {info['calibration_serial']}, crc 0x{int(info['calibration_crc']):04X}"
        if status == "valid"
        else f"{status} (nominal)"
    )
    again = "flash the model again (host flash --model DIR) to quantise it with the board's record as it is now"
    if q.crc is not None and (status != "valid" or int(info["calibration_crc"]) != q.crc):
        lines.append(
            f"WARNING: the readout was quantised with board record serial {q.serial}, crc 0x{q.crc:04X}, an "
            f"older record than this board's ({now}): {again}"
        )
    elif q.crc is None and status == "valid":
        lines.append(
            f"WARNING: the readout was quantised through the NOMINAL calibration (the board's record was "
            f"{q.board_status}); this board now has {now}: {again}"
        )
    return lines


@dataclass(frozen=True)
class KnownReadout:
    """A header whose weights hash is the board's: where it is, its training range and trials, and
    the calibration a psi model was quantised through."""

    weights_hash: int
    source: str
    input_range: InputRange | None
    provenance: tuple[str, ...]
    quantised_with: QuantisedWith | None = None


def _env_headers(environ: Mapping[str, str]) -> list[Path]:
    out: list[Path] = []
    for item in filter(None, environ.get(HEADERS_ENV, "").split(os.pathsep)):
        p = Path(item).expanduser()
        out += [p / "readout_weights.h", *sorted(p.glob("*/readout_weights.h"))] if p.is_dir() else [p]
    return out


def find_readout(
    weights_hash: int, project: Path = paths.REPO, extra: Sequence[Path] = (), environ: Mapping[str, str] | None = None
) -> KnownReadout | None:
    """The first header of ``extra``, then ``$PNEUMARC_HEADERS``, then :data:`HEADERS` (under
    ``project``) whose numbers hash to ``weights_hash``; one with a training range is preferred.
    None when none does. Unreadable or foreign headers are skipped: they are not the board's."""
    from pneumarc.train.header import parse_header

    found: list[KnownReadout] = []
    env = _env_headers(os.environ if environ is None else environ)
    for path in [*extra, *env, *(project / h for h in HEADERS)]:
        try:
            text = Path(path).read_text(encoding="utf-8")
            parsed = parse_header(text, str(path))
        except (OSError, UnicodeDecodeError, PneumaError):
            continue
        if parsed.hash == weights_hash:
            shown = Path(path).relative_to(project) if Path(path).is_relative_to(project) else Path(path)
            found.append(
                KnownReadout(weights_hash, str(shown), parsed.input_range, parsed.provenance, header_calibration(text))
            )
    with_range = [k for k in found if k.input_range is not None]
    picked = with_range or found
    return picked[0] if picked else None


def describe(info: Mapping[str, Any], known: KnownReadout | None) -> list[str]:
    """Lines for ``host info``: whether the board checks its training range, and what its readout was trained on."""
    h = f"0x{info['weights_hash']:08X}"
    if info.get("readout_range_check"):
        lines = [
            "readout range check: on: θ̂ is flagged readout_out_of_range while an input is outside the training range"
        ]
    else:
        lines = [
            "readout range check: OFF: this header carries no training range, so θ̂ is never flagged "
            "(retrain with `host train` and `host flash` it)"
        ]
    if known is None:
        lines.append(
            f"readout provenance: unknown: weights hash {h} is in none of this checkout's headers "
            f"({', '.join(HEADERS)}, ${HEADERS_ENV}); flash the board from here, or add its model "
            f"folder to ${HEADERS_ENV}"
        )
        return lines
    lines.append(f"readout provenance: {known.source} (hash {h}), trained on:")
    lines += [f"  {p}" for p in known.provenance] or ["  (the header names no trials)"]
    if known.input_range is not None:
        lines.append(f"  training range (counts): {known.input_range.describe()}")
    return lines + calibration_notes(known.quantised_with, info)


def metadata(info: Mapping[str, Any], known: KnownReadout | None) -> dict[str, Any]:
    """The ``readout`` entry of a trial's metadata: the hash, the range check, and the header's provenance."""
    return {
        "weights_hash": f"0x{info['weights_hash']:08X}",
        "range_check": bool(info.get("readout_range_check")),
        "header": known.source if known else None,
        "trained_on": list(known.provenance) if known else None,
        "input_range": known.input_range.to_dict() if known and known.input_range else None,
        "quantised_with": known.quantised_with.source if known and known.quantised_with else None,
        "quantised_with_outdated": any(
            line.startswith("WARNING") for line in calibration_notes(known.quantised_with, info)
        )
        if known and known.quantised_with
        else None,
    }


def outside_note(known: KnownReadout | None, counts: Sequence[int]) -> str:
    """``(P2 above)``: which pouches of one tick's counts are outside the known range ('' when unknown or none)."""
    if known is None or known.input_range is None:
        return ""
    where = known.input_range.outside(counts)
    return f"({', '.join(where)})" if where else "(earlier in the readout's window)"
