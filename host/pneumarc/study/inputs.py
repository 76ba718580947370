"""The study's inputs: the trial files found in paths and folders, the check that they can be compared
(complete, long enough, sampled alike), and what their metadata says that bears on the comparison.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.study import metrics as M
from pneumarc.study.per_trial import LAGS, UNDECLARED
from pneumarc.train.dataset import MARGIN_S, sanity_findings, trial_name
from pneumarc.trial import FORMAT_NAME, Trial, integrity_problem

RATE_TOLERANCE = 0.02  # two trials whose sampling rates differ by more than 2 % are not compared


def find_trials(paths: Sequence[str | os.PathLike[str]]) -> list[Path]:
    """Trial names (NAME, without .csv) from files and folders (a folder: every trial sidecar in it)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = []
            for meta in sorted(p.glob("*.json")):
                try:
                    doc = json.loads(meta.read_text(encoding="utf-8"))
                except (OSError, ValueError):  # not UTF-8 or not JSON: not a trial sidecar
                    continue
                if isinstance(doc, dict) and doc.get("format") == FORMAT_NAME:
                    found.append(meta.with_suffix(""))
            if not found:
                raise PneumaError(f"{p}: no trial files in this folder (NAME.json with NAME.csv beside it)")
            out += found
        else:
            name = p.with_suffix("") if p.suffix in (".csv", ".json") else p
            out.append(name)
    if not out:
        raise PneumaError("give the trials to study: files or campaign folders")
    seen = set()
    unique = []
    for name in out:
        key = os.path.normpath(name)
        if key not in seen:
            seen.add(key)
            unique.append(name)
    return unique


def sampling_rate_hz(trial: Trial) -> float:
    """The firmware's tick rate for a recorded trial; 1 / median Δt for an imported log."""
    if (trial.meta.get("source") or {}).get("kind") != "import":
        hz = (trial.meta.get("firmware") or {}).get("tick_hz")
        if hz:
            return float(hz)
    t = trial.ticks.get("t_s")
    if t is None or len(t) < 2:
        raise PneumaError(f"{trial_name(trial)}: no t_s column to tell its sampling rate")
    return 1.0 / float(np.median(np.diff(t)))


def sensor_map(trial: Trial) -> str:
    """What the five pouch columns were read from: the firmware's wiring for a recorded trial,
    "the sensing column's P1..P5 (lab log)" for an import (its mapping names P1..P5 itself)."""
    source = trial.meta.get("source") or {}
    if source.get("kind") == "import":
        return "a lab log's P1..P5 of the sensing column, as its import mapping names them"
    fw = trial.meta.get("firmware") or {}
    wiring = fw.get("pouch_wiring") or fw.get("pouch_map")
    if not wiring:
        return "unknown (no firmware pouch map in its metadata)"
    return "P1..P5 on " + ", ".join(map(str, wiring))


def check_comparable(trials: Sequence[Trial], margin_s: float = MARGIN_S, allow_incomplete: bool = False) -> None:
    """PneumaError (one line) unless every trial is complete (or ``allow_incomplete``), long enough,
    and sampled alike."""
    for t in trials:
        problem = integrity_problem(t)
        if problem and not allow_incomplete:
            raise PneumaError(
                f"{problem}: re-record it (host campaign re-records it when run again), leave it out, "
                "or study it anyway with --allow-incomplete"
            )
    for t in trials:
        ts = t.ticks.get("t_s")
        length = float(ts[-1] - ts[0]) if ts is not None and len(ts) else 0.0
        need_s = 2 * margin_s + (max(LAGS, M.DELAYS + 1) + 3) / (sampling_rate_hz(t) if length > 0 else 100.0)
        if length < need_s:
            raise PneumaError(
                f"{trial_name(t)} lasts {length:.1f} s: too short for the study, which drops "
                f"{margin_s:g} s at each end and then needs {LAGS} lags and {M.DELAYS} delays "
                f"(at least {need_s:.1f} s)"
            )
    rates = [(sampling_rate_hz(t), t) for t in trials]
    r0, t0 = rates[0]
    for r, t in rates[1:]:
        if abs(r - r0) > RATE_TOLERANCE * r0:
            raise PneumaError(
                f"mixed sampling rates: {trial_name(t0)} at {r0:.1f} Hz, {trial_name(t)} at {r:.1f} Hz: "
                f"the {LAGS} lags would span different times; study them apart"
            )
    maps = [(sensor_map(t), t) for t in trials]
    m0, t0 = maps[0]
    for m, t in maps[1:]:
        if m != m0:
            raise PneumaError(
                f"mixed sensor maps: {trial_name(t0)} has {m0}; {trial_name(t)} has {m}: "
                "the pouches would not be the same sensors; study them apart"
            )


def missing_from_campaigns(paths: Sequence[str | os.PathLike[str]], found: Sequence[Path]) -> list[str]:
    """For each campaign folder given, the planned trials that are not there (or not complete)."""
    notes = []
    have = {os.path.normpath(n) for n in found}
    for p in map(Path, paths):
        manifest = p / "campaign.json"
        if not (p.is_dir() and manifest.exists()):
            continue
        try:
            planned = [t["name"] for t in json.loads(manifest.read_text(encoding="utf-8")).get("plan", [])]
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            continue
        missing = [n for n in planned if os.path.normpath(p / n) not in have]
        if missing:
            notes.append(
                f"{p}: {len(missing)} of the campaign's {len(planned)} planned trials are not there: "
                f"{', '.join(missing)}"
            )
    return notes


def data_notes(trials: Sequence[Trial]) -> list[str]:
    """What the trials' metadata says that bears on the comparison with the paper."""
    notes = []
    virtual = [t for t in trials if str((t.meta.get("source") or {}).get("port", "")).startswith("socket://")]
    if virtual:
        notes.append(
            f"{len(virtual)} trial(s) come from the virtual rig: the real firmware on a simulated board, the "
            "lab's calibrated twin (soft-robotic-arm) as the arm; their numbers are the twin's, not the "
            "lab arm's"
        )
    short = sorted({float((t.meta.get("trial") or {}).get("duration_s") or 0) for t in trials} - {0.0})
    if short and short[0] < 200:
        kept = short[0] - 2 * MARGIN_S
        notes.append(
            f"trials of {', '.join(f'{d:g}' for d in short)} s, the paper's are 200 s: after the margins "
            f"the shortest trains on {0.7 * kept:.0f} s and tests on {0.3 * kept:.0f} s (the paper: 126 and "
            "54 s), a few of the 10 s periods"
        )
    for t in trials:
        src = t.meta.get("source") or {}
        name = trial_name(t)
        problem = integrity_problem(t)
        if problem:
            notes.append(f"{problem} (studied anyway: --allow-incomplete)")
        notes += [f"{name}: {finding}" for finding in sanity_findings(t)]
        if src.get("kind") == "import":
            rate = src.get("pouch_update_rate_hz")
            if rate is not None and "sanity" not in t.meta:  # a newer import says it among its findings
                notes.append(
                    f"{name}: a lab log; its pouch pressures take a new value on {rate:.1f} Hz of rows "
                    "(the logger repeats the last reading), so 20 lags hold a few distinct readings"
                )
            sc = src.get("sensing_command") or {}
            if sc and sc.get("max_psi") is not None and sc.get("min_psi") is not None and sc["max_psi"] > sc["min_psi"]:
                notes.append(
                    f"{name}: the sensing column's own regulator ({sc.get('column')}) moves "
                    f"{sc['min_psi']:.1f}-{sc['max_psi']:.1f} psi: the column is driven, neither the "
                    "paper's sealed nor its coupled column charged to P0 and closed"
                )
        settings = t.meta.get("trial") or {}
        if not settings.get("topology"):
            notes.append(f"{name}: topology not declared: it is in the '{UNDECLARED}' column, not the paper's")
        w = settings.get("waveform")
        if w and w not in ("axial", "circular", "triangular"):
            notes.append(f"{name}: waveform {w!r} is not one of the paper's three")
    return notes
