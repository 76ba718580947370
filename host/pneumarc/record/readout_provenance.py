"""Which readout a board runs, and what it was trained on: its weights hash looked up in local headers.

The firmware reports only its ``weights_hash``; the headers ``host train`` writes carry their
training range and trials (``shared/readout_format.md`` §8). ``host info``, ``host monitor`` and
``host record`` look the hash up here (:func:`find_readout`).
"""

from __future__ import annotations

import os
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
class KnownReadout:
    """A header whose weights hash is the board's: where it is, its training range and trials."""

    weights_hash: int
    source: str
    input_range: InputRange | None
    provenance: tuple[str, ...]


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
            parsed = parse_header(Path(path).read_text(encoding="utf-8"), str(path))
        except (OSError, UnicodeDecodeError, PneumaError):
            continue
        if parsed.hash == weights_hash:
            shown = Path(path).relative_to(project) if Path(path).is_relative_to(project) else Path(path)
            found.append(KnownReadout(weights_hash, str(shown), parsed.input_range, parsed.provenance))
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
    return lines


def metadata(info: Mapping[str, Any], known: KnownReadout | None) -> dict[str, Any]:
    """The ``readout`` entry of a trial's metadata: the hash, the range check, and the header's provenance."""
    return {
        "weights_hash": f"0x{info['weights_hash']:08X}",
        "range_check": bool(info.get("readout_range_check")),
        "header": known.source if known else None,
        "trained_on": list(known.provenance) if known else None,
        "input_range": known.input_range.to_dict() if known and known.input_range else None,
    }


def outside_note(known: KnownReadout | None, counts: Sequence[int]) -> str:
    """``(P2 above)``: which pouches of one tick's counts are outside the known range ('' when unknown or none)."""
    if known is None or known.input_range is None:
        return ""
    where = known.input_range.outside(counts)
    return f"({', '.join(where)})" if where else "(earlier in the readout's window)"
