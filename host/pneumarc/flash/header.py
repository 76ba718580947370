"""The readout header ``host flash`` installs: a ``host train --out`` folder, a ``model.json``, a
header file, or the project's own; checked against this firmware's weights format before use.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from pneumarc import paths
from pneumarc.errors import PneumaError
from pneumarc.train.header import ParsedHeader, generate_header, parse_header

HEADER_IN_PROJECT = Path("firmware") / "include" / "readout_weights.h"
HEADER_NAME = "readout_weights.h"


@dataclass(frozen=True)
class Header:
    """A weights header to flash: its text, where it came from, and its numbers."""

    text: str
    source: str
    parsed: ParsedHeader

    @property
    def hash(self) -> int:
        return self.parsed.hash

    def describe(self) -> str:
        m = self.parsed.model
        pouches = ",".join(f"P{s + 1}" for s in m.sensors)
        kind = "trained" if self.parsed.trained else "untrained"
        return f"{self.source} ({kind}, {pouches} x {m.lags} lags, weights hash 0x{self.hash:08X})"


def read_header(model: str | os.PathLike[str] | None, project: Path = paths.REPO) -> Header:
    """The header to flash: ``model`` is a ``host train --out`` folder (its ``readout_weights.h``,
    else its ``model.json``), a ``model.json``, a header file, or None for the project's own
    ``firmware/include/readout_weights.h``. PneumaError for anything that is not a header of
    this firmware's weights format."""
    if model is None:
        path = project / HEADER_IN_PROJECT
    else:
        path = Path(model)
        if path.is_dir():
            path = path / HEADER_NAME if (path / HEADER_NAME).is_file() else path / "model.json"
    if path.suffix == ".json":
        from pneumarc.train.pipeline import load

        readout = load(path)
        if readout.quantised is None:
            raise PneumaError(f"{path}: no header: {readout.fixed_unavailable}")
        text = generate_header(readout)
    else:
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise PneumaError(
                f"{path} not found (give a `host train --out` folder, its model.json or a readout_weights.h)"
            ) from None
        except (OSError, UnicodeDecodeError) as e:
            raise PneumaError(f"{path}: cannot read it ({getattr(e, 'strerror', None) or e})") from None
    return Header(text, str(path), parse_header(text, str(path)))
