"""The sensing column's latest charge, kept between commands: ``host bench charge`` writes
``<bench folder>/latest-charge.json`` after a PASS (:func:`write_latest_charge`); ``host record``
puts it into a trial's metadata as ``bench_charge`` and warns when the trial disagrees with it or
it is old (:func:`charge_for_trial`). README "Bench day".
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from pneumarc.errors import PneumaError

LATEST_CHARGE = "latest-charge.json"
"""Not ``*_charge.json``, the name of the charge reports in the day folders."""
MAX_AGE_S = 24 * 3600.0
"""A charge older than a day is not the column of today's trials: the lab charges before a day's first."""
FORMAT = 1


@dataclass(frozen=True)
class ChargeState:
    """A charge that passed: when (UTC), the topology, the P0 asked and reached per pouch (psi,
    P1..P5), the tolerance it was held to, the board's calibration record (status, serial, date,
    CRC) that turned the counts into psi, and the report it comes from."""

    written: datetime
    topology: str
    p0_psi: float
    achieved_psi: tuple[float, ...]
    tolerance_psi: float
    calibration_board: dict[str, Any] = field(default_factory=dict)
    report: str | None = None

    def age_s(self, now: datetime | None = None) -> float:
        """Seconds since the charge (``now``: the current UTC time)."""
        return ((now or datetime.now(timezone.utc)) - self.written).total_seconds()

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "written_utc": self.written.astimezone(timezone.utc).isoformat(timespec="seconds"),
            "topology": self.topology,
            "p0_psi": self.p0_psi,
            "achieved_psi": list(self.achieved_psi),
            "tolerance_psi": self.tolerance_psi,
            "calibration_board": self.calibration_board,
            "report": self.report,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ChargeState:
        try:
            written = datetime.fromisoformat(d["written_utc"])
            if written.tzinfo is None:
                raise ValueError("written_utc has no time zone")
            achieved = tuple(float(v) for v in d["achieved_psi"])
            state = cls(
                written=written,
                topology=str(d["topology"]),
                p0_psi=float(d["p0_psi"]),
                achieved_psi=achieved,
                tolerance_psi=float(d["tolerance_psi"]),
                calibration_board=dict(d.get("calibration_board") or {}),
                report=d.get("report"),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise PneumaError(f"not a bench charge record: {type(e).__name__} {e}") from None
        if not all(math.isfinite(v) for v in (state.p0_psi, state.tolerance_psi, *achieved)):
            raise PneumaError("not a bench charge record: a pressure that is not a number")
        return state


def latest_charge_path(root: Path) -> Path:
    return Path(root) / LATEST_CHARGE


def write_latest_charge(root: Path, state: ChargeState) -> Path:
    """Writes ``state`` as ``root/latest-charge.json`` (through a temporary file, so a reader never sees half)."""
    path = latest_charge_path(root)
    tmp = path.with_name(path.name + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(state.to_dict(), indent=2) + "\n")
        tmp.replace(path)
    except OSError as e:
        raise PneumaError(f"cannot write the latest charge {path}: {e.strerror or e}") from e
    return path


def read_latest_charge(root: Path) -> ChargeState | None:
    """The latest charge under ``root`` (None when there is none); PneumaError naming the file if it cannot be read."""
    path = latest_charge_path(root)
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as e:
        raise PneumaError(f"cannot read the latest charge {path}: {e.strerror or e}") from e
    try:
        data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
    except ValueError as e:
        raise PneumaError(f"{path}: not a bench charge record ({e})") from None
    try:
        return ChargeState.from_dict(data)
    except PneumaError as e:
        raise PneumaError(f"{path}: {e}") from None


def latest_charge(root: Path, now: datetime | None = None) -> tuple[ChargeState, float] | None:
    """The latest charge under ``root`` and its age in seconds, or None when there is none."""
    state = read_latest_charge(root)
    return None if state is None else (state, state.age_s(now))


def charge_for_trial(
    root: Path, p0_psi: float | None, topology: str | None, now: datetime | None = None
) -> tuple[dict[str, Any] | None, list[str]]:
    """What a trial records as ``bench_charge`` (the latest charge with its age and file; None when
    there is none) and the warnings to print: a charge older than :data:`MAX_AGE_S`, a declared
    ``p0_psi`` further than the charge's tolerance from the P0 it reached, another topology, or a
    record that cannot be read (then recorded as its error)."""
    path = latest_charge_path(root)
    try:
        found = latest_charge(root, now)
    except PneumaError as e:
        return {"file": str(path), "error": str(e)}, [f"WARNING: bench charge: {e}"]
    if found is None:
        return None, []
    state, age = found
    warnings = []
    if age > MAX_AGE_S:
        warnings.append(
            f"WARNING: bench charge: the latest charge ({path}) is {age / 3600:.1f} h old, more than a day: "
            "charge the column again (host bench charge) before the day's trials"
        )
    if topology is not None and topology != state.topology:
        warnings.append(
            f"WARNING: bench charge: the trial declares --topology {topology}, the latest charge was {state.topology}"
        )
    if p0_psi is not None:
        far = far_pouches(state.achieved_psi, p0_psi, state.tolerance_psi)
        if far or abs(p0_psi - state.p0_psi) > state.tolerance_psi:
            reached = ", ".join(f"P{i + 1} {v:.3f}" for i, v in enumerate(state.achieved_psi))
            warnings.append(
                f"WARNING: bench charge: the trial declares --p0 {p0_psi:g} psi, the latest charge asked "
                f"{state.p0_psi:g} psi and reached {reached} psi (tolerance {state.tolerance_psi:g} psi)"
            )
    return {**state.to_dict(), "file": str(path), "age_s": round(age, 1)}, warnings


def far_pouches(achieved_psi: Sequence[float], p0_psi: float, tolerance_psi: float) -> list[int]:
    """The pouches (1..5) whose pressure is further than ``tolerance_psi`` from ``p0_psi``."""
    return [i + 1 for i, v in enumerate(achieved_psi) if not abs(v - p0_psi) <= tolerance_psi]
