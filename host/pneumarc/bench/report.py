"""What a bench check found: :class:`Check` rows with PASS/FAIL, the :class:`Limit` each was held
to and where that limit comes from, written as JSON (and a PNG where a picture helps) into the
day's folder: :class:`BenchReport`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

from pneumarc.errors import PneumaError

Verdict = Literal["PASS", "FAIL", "SKIP"]
"""SKIP: the check could not be made (a sensor the rig does not have); it never fails a report."""

Figure = Callable[[Path], None]
"""Draws the report's picture into the PNG path it is given."""


@dataclass(frozen=True)
class Limit:
    """A pass/fail limit: ``value`` in ``unit``, and the ``source`` it comes from (datasheet, paper, lab)."""

    name: str
    value: float
    unit: str
    source: str


@dataclass(frozen=True)
class Check:
    """One verdict: ``quantity`` of ``subject`` (a pouch ``P3``, a device ``0x60``) measured as
    ``value`` ``unit`` against ``limit`` (None when nothing is compared)."""

    subject: str
    quantity: str
    value: float | str | None
    unit: str
    verdict: Verdict
    limit: Limit | None = None
    note: str = ""

    def value_text(self) -> str:
        v = self.value
        if v is None:
            return "-"
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.4g}"
        return str(v)

    def limit_text(self) -> str:
        return "" if self.limit is None else f"{self.limit.value:g} {self.limit.unit}"


def utc_now() -> datetime:
    return datetime.now(timezone.utc)


@dataclass
class BenchReport:
    """The checks of one bench command, the numbers behind them (``data``), the board it ran on."""

    check: str
    checks: list[Check] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)
    board: dict[str, Any] = field(default_factory=dict)
    started: datetime = field(default_factory=utc_now)

    @property
    def passed(self) -> bool:
        return all(c.verdict != "FAIL" for c in self.checks)

    @property
    def verdict(self) -> str:
        return "PASS" if self.passed else "FAIL"

    def failures(self) -> list[Check]:
        return [c for c in self.checks if c.verdict == "FAIL"]

    def limits(self) -> list[Limit]:
        """Each limit once, in the order the checks use them."""
        seen: dict[str, Limit] = {}
        for c in self.checks:
            if c.limit is not None:
                seen.setdefault(c.limit.name, c.limit)
        return list(seen.values())

    def table(self) -> str:
        """The checks as an aligned text table, then the verdict and the failures by name."""
        rows = [("check", "subject", "quantity", "value", "unit", "limit", "verdict", "note")]
        rows += [
            (self.check, c.subject, c.quantity, c.value_text(), c.unit, c.limit_text(), c.verdict, c.note)
            for c in self.checks
        ]
        return format_table(rows) + "\n" + self.summary()

    def summary(self) -> str:
        bad = self.failures()
        if not bad:
            return f"bench {self.check}: PASS ({len(self.checks)} checks)"
        names = ", ".join(sorted({c.subject for c in bad}))
        return f"bench {self.check}: FAIL ({len(bad)} of {len(self.checks)} checks: {names})"

    def to_dict(self) -> dict[str, Any]:
        return {
            "check": self.check,
            "verdict": self.verdict,
            "started_utc": self.started.isoformat(timespec="seconds"),
            "checks": [_check_dict(c) for c in self.checks],
            "limits": [asdict(limit) for limit in self.limits()],
            "data": self.data,
            "board": self.board,
        }

    def write(self, root: Path, figure: Figure | None = None) -> list[Path]:
        """``root/YYYY-MM-DD/HHMMSS_<check>.json`` (and ``.png`` when ``figure`` is given and
        matplotlib is installed); returns the files written."""
        folder = day_folder(root, self.started)
        stem = folder / f"{self.started:%H%M%S}_{self.check}"
        written = []
        json_path = stem.with_suffix(".json")
        try:
            folder.mkdir(parents=True, exist_ok=True)
            json_path.write_text(json.dumps(self.to_dict(), indent=2, allow_nan=True, default=_jsonable) + "\n")
        except OSError as e:
            raise PneumaError(f"cannot write the bench report {json_path}: {e.strerror or e}") from e
        written.append(json_path)
        if figure is not None and plotting_available():
            png = stem.with_suffix(".png")
            figure(png)
            written.append(png)
        return written


def _check_dict(c: Check) -> dict[str, Any]:
    d = {k: v for k, v in asdict(c).items() if k != "limit"}
    d["limit"] = None if c.limit is None else asdict(c.limit)
    return d


def day_folder(root: Path, when: datetime) -> Path:
    """The folder of one bench day under ``root``: ``root/YYYY-MM-DD`` (UTC)."""
    return Path(root) / f"{when.astimezone(timezone.utc):%Y-%m-%d}"


def plotting_available() -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
    except ImportError:
        return False
    return True


def format_table(rows: Sequence[Sequence[str]]) -> str:
    """Left-aligned columns, two spaces apart, trailing blanks trimmed."""
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(str(v).ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in rows)


def _jsonable(value: Any) -> Any:
    try:
        import numpy as np
    except ImportError:  # pragma: no cover - numpy is a dependency
        raise TypeError(repr(value)) from None
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
