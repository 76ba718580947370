"""Data sanity of an imported log: what ``host import`` reports and records as ``meta["sanity"]``
(a list of ``{"code", "message"}``, empty when all is fine; ``shared/trial_format.md``, "Imported trials").

Codes: ``dead_channel``, ``mocap_never_valid``, ``mocap_partly_valid``, ``rate_off_nominal``,
``sample_and_hold``, ``pouch_choice_uncertain``.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from pneumarc.importer.infer import DEAD_STD_PSI

if TYPE_CHECKING:
    from pneumarc.importer.log_import import ImportedLog

NOMINAL_HZ = 100.0
"""The firmware's tick rate and the lab logger's target (main.py sleeps 10 ms per row)."""
RATE_TOLERANCE = 0.01
"""A row rate more than 1 % from nominal is reported."""
LAGS = 20
"""The paper's readout history: 20 lags, 0.2 s at 100 Hz."""
PARTLY_VALID = 0.95
"""Mocap valid on fewer rows than this fraction is reported."""
HELD_ROWS = 2.0
"""Pouch readings that stay the same for this many rows or more on average are sample-and-hold."""


def _finding(code: str, message: str) -> dict[str, str]:
    return {"code": code, "message": message}


def check(log: ImportedLog) -> list[dict[str, str]]:
    """The sanity findings of ``log`` (see the module docstring for the codes)."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # NaN-only or one-row columns
        return _check(log)


def _check(log: ImportedLog) -> list[dict[str, str]]:
    out: list[dict[str, str]] = []
    m = log.mapping
    t = log.ticks["t_s"]
    n = len(t)
    duration = float(t[-1]) if n else 0.0
    p = np.column_stack([log.ticks[f"p{i}_psi"] for i in range(1, 6)])
    for i, col in enumerate(m.pouches):
        v = p[:, i]
        s = float(np.nanstd(v)) if np.isfinite(v).any() else float("nan")
        if not s >= DEAD_STD_PSI:
            out.append(
                _finding(
                    "dead_channel",
                    f"P{i + 1} ({col}) is constant: std {s:.4f} psi over {duration:.1f} s "
                    f"(< {DEAD_STD_PSI} psi: a dead or unconnected channel)",
                )
            )
    rate = None
    if n > 2:
        dt = float(np.median(np.diff(t)))
        rate = 1.0 / dt if dt > 0 else None
        if rate is not None and abs(rate - NOMINAL_HZ) > RATE_TOLERANCE * NOMINAL_HZ:
            out.append(
                _finding(
                    "rate_off_nominal",
                    f"rows come at {rate:.1f} Hz (median interval {1e3 * dt:.2f} ms), "
                    f"not the nominal {NOMINAL_HZ:.0f} Hz: {LAGS} lags span {LAGS * dt:.3f} s, not "
                    f"{LAGS / NOMINAL_HZ:.1f} s",
                )
            )
    if n > 2 and rate:
        changes = [int((np.diff(p[:, i])[np.isfinite(np.diff(p[:, i]))] != 0).sum()) for i in range(5)]
        held = float(np.median([n / (c + 1) for c in changes]))  # mean length of a run of equal readings
        if held >= HELD_ROWS:
            eff = rate / held
            out.append(
                _finding(
                    "sample_and_hold",
                    f"pouch readings repeat for {held:.1f} rows on average (new values "
                    f"at {eff:.1f} Hz under {rate:.1f} Hz rows): {LAGS} lags ({LAGS / rate:.2f} s) hold "
                    f"only {LAGS / held:.2g} distinct readings per pouch",
                )
            )
    if not m.has_mocap:
        out.append(_finding("mocap_never_valid", "the log has no mocap columns: no ground-truth theta"))
    else:
        valid = float(log.ticks["mocap_valid"].mean()) if n else 0.0
        if valid == 0:
            cols = [c for b in m.bodies for c in m.bodies[b]]
            zero = all(log.mocap.get(f"rb{b}_tracked", np.zeros(0)).sum() == 0 for b in m.bodies)
            why = (
                "no rigid body is ever tracked (every mocap cell is 0 or empty)"
                if zero
                else "the reference and the tip are never tracked together within --max-gap"
            )
            out.append(
                _finding(
                    "mocap_never_valid",
                    f"mocap valid on 0.0 % of rows: {why} in {len(cols)} mocap columns; no ground-truth theta",
                )
            )
        elif valid < PARTLY_VALID:
            out.append(
                _finding(
                    "mocap_partly_valid", f"mocap valid on {100 * valid:.1f} % of rows; theta is empty on the others"
                )
            )
    ev = log.evidence
    if ev is not None and not ev.get("clear", True):
        out.append(_finding("pouch_choice_uncertain", ev.get("note", "")))
    return out


def mocap_refusal(findings: list[dict[str, Any]], label: str) -> str | None:
    """The one-line refusal when there is no ground truth at all (``--no-mocap-ok`` imports anyway)."""
    for f in findings:
        if f["code"] == "mocap_never_valid":
            return (
                f"{label}: {f['message']}; a trial without theta cannot be trained or scored: pass "
                "--no-mocap-ok to import the pressures anyway"
            )
    return None
