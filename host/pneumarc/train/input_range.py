"""The training inputs' per-pouch range and provenance: what a readout was fitted on (``shared/readout_format.md`` §8).

:func:`training_range` takes the range; :func:`header_lines` and :func:`parse_header_range` carry it
into and out of ``readout_weights.h``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pneumarc.calibration import Calibration
from pneumarc.errors import PneumaError
from pneumarc.train.fixed import COUNT_MAX, emulate_range_flag

MARGIN_FRACTION = 0.25  # each side: a quarter of the trained span ...
MARGIN_MIN_COUNTS = 8  # ... and at least 8 counts (11 mpsi at ±6.144 V), see §8
RANGE_DEFINE = "PNEUMARC_READOUT_HAS_RANGE"


def margin_counts(lo: int, hi: int) -> int:
    """The margin added on each side of a trained range lo..hi: max(8, ceil((hi - lo) / 4)) counts."""
    return max(MARGIN_MIN_COUNTS, math.ceil(MARGIN_FRACTION * (hi - lo)))


@dataclass(frozen=True)
class InputRange:
    """Per selected pouch (0-based ``sensors``): the trained min..max and the checked min..max, in counts."""

    sensors: tuple[int, ...]
    min_counts: tuple[int, ...]
    max_counts: tuple[int, ...]
    trained_min: tuple[int, ...] | None = None  # None when read back from a header, which holds the checked range
    trained_max: tuple[int, ...] | None = None

    @classmethod
    def from_trained(cls, sensors: Sequence[int], lo: Sequence[int], hi: Sequence[int]) -> InputRange:
        """The checked range of trained minima ``lo`` and maxima ``hi``: each widened by its margin, within 0..32767."""
        margins = [margin_counts(a, b) for a, b in zip(lo, hi, strict=True)]
        return cls(
            tuple(int(s) for s in sensors),
            tuple(max(0, int(a) - m) for a, m in zip(lo, margins, strict=True)),
            tuple(min(COUNT_MAX, int(b) + m) for b, m in zip(hi, margins, strict=True)),
            tuple(int(v) for v in lo),
            tuple(int(v) for v in hi),
        )

    def flags(self, raw: Any, lags: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(flag (T,), below (T, 5), above (T, 5)) of ``raw`` (T, 5) counts from a reset on, as the firmware sets
        them (:func:`pneumarc.train.fixed.emulate_range_flag`)."""
        return emulate_range_flag(self.sensors, self.min_counts, self.max_counts, raw, lags)

    def outside(self, counts: Sequence[int]) -> list[str]:
        """The pouches of one tick's ``counts`` (by pouch) outside the checked range: ``["P2 above"]``."""
        out = []
        for s, lo, hi in zip(self.sensors, self.min_counts, self.max_counts, strict=True):
            c = max(0, int(counts[s]))
            if c < lo:
                out.append(f"P{s + 1} below")
            elif c > hi:
                out.append(f"P{s + 1} above")
        return out

    def describe(self) -> str:
        """``P1 4485..4559, P2 ...`` (the checked range, counts)."""
        return ", ".join(
            f"P{s + 1} {lo}..{hi}" for s, lo, hi in zip(self.sensors, self.min_counts, self.max_counts, strict=True)
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "sensors": [f"P{s + 1}" for s in self.sensors],
            "unit": "ADC counts, clamped to 0..32767",
            "trained_min": list(self.trained_min) if self.trained_min is not None else None,
            "trained_max": list(self.trained_max) if self.trained_max is not None else None,
            "margin_rule": f"max({MARGIN_MIN_COUNTS}, ceil(span * {MARGIN_FRACTION:g})) counts each side",
            "min_counts": list(self.min_counts),
            "max_counts": list(self.max_counts),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InputRange:
        try:
            sensors = tuple(int(str(s).lstrip("P")) - 1 for s in d["sensors"])
            lo, hi = (tuple(int(v) for v in d[k]) for k in ("min_counts", "max_counts"))
            trained = [
                tuple(int(v) for v in d[k]) if d.get(k) is not None else None for k in ("trained_min", "trained_max")
            ]
            return cls(sensors, lo, hi, *trained)
        except (KeyError, TypeError, ValueError) as e:
            raise PneumaError(f"input range: not a range record ({e})") from None


def covered_rows(idx: np.ndarray, lags: int, n_rows: int) -> np.ndarray:
    """Which of ``n_rows`` rows are a lag of some sample whose newest row is in ``idx``."""
    edges = np.zeros(n_rows + 1, dtype=np.int64)
    np.add.at(edges, np.maximum(idx - (lags - 1), 0), 1)
    np.add.at(edges, idx + 1, -1)
    return np.cumsum(edges[:n_rows]) > 0


def training_range(
    samples: Sequence[Any], sensors: Sequence[int], source: str, calibration: Calibration | None
) -> InputRange | None:
    """The checked range over the training part of ``samples`` (:class:`pneumarc.train.dataset.TrialSamples`),
    in counts; None for a psi model without a calibration (it has no counts, and no header).

    :func:`training_range` takes, per selected pouch, the lowest and highest clamped count that the
    training samples fed to the readout (every row that is a lag of a training sample; an imported
    log's psi through the calibration the model is quantised with), and widens it by
    :func:`margin_counts`. The firmware flags a tick whose counts leave it (``readout_out_of_range``,
    ``shared/readout_format.md`` §8); :func:`pneumarc.train.fixed.emulate_range_flag` is that flag on
    the host. :func:`header_lines` and :func:`parse_header_range` carry both into and out of
    ``readout_weights.h``.
    """
    if source == "psi" and calibration is None:
        return None
    lo = np.full(len(sensors), np.inf)
    hi = np.full(len(sensors), -np.inf)
    for s in samples:
        rows = s.signals[covered_rows(s.idx[: s.n_train], s.lags, len(s.signals))]
        if not len(rows):
            continue
        if source == "psi":
            from pneumarc.train.quantise import psi_to_counts

            assert calibration is not None
            rows = psi_to_counts(rows[:, :, None], sensors, calibration)[:, :, 0]
        lo = np.minimum(lo, rows.min(axis=0))
        hi = np.maximum(hi, rows.max(axis=0))
    if not np.all(np.isfinite(lo)):
        return None
    return InputRange.from_trained(sensors, lo.astype(int).tolist(), hi.astype(int).tolist())


def provenance(trials: Sequence[dict[str, Any]]) -> list[str]:
    """One line per training trial: ``NAME (sealed, P0 2 psi, circular, recorded 2026-12-14, sha256 89c7...)``."""
    out = []
    for t in trials:
        bits = [
            f"topology {t.get('topology') or 'unknown'}",
            f"P0 {t['p0_psi']:g} psi" if isinstance(t.get("p0_psi"), (int, float)) else "P0 unknown",
        ]
        if t.get("waveform"):
            bits.append(f"waveform {t['waveform']}")
        if t.get("recorded_utc"):
            bits.append(f"recorded {t['recorded_utc']}")
        if t.get("sha256"):
            bits.append(f"sha256 {t['sha256'][:16]}")
        out.append(f"{t['name']} ({', '.join(bits)})")
    return out


def trial_provenance(meta: dict[str, Any]) -> dict[str, Any]:
    """Topology, P0, waveform and recording date from a trial's metadata (what its recorder was told)."""
    trial, source = meta.get("trial"), meta.get("source")
    trial = trial if isinstance(trial, dict) else {}
    source = source if isinstance(source, dict) else {}
    recorded = trial.get("start_time_utc")
    return {
        "topology": trial.get("topology"),
        "p0_psi": trial.get("p0_psi"),
        "waveform": trial.get("waveform"),
        "recorded_utc": recorded if isinstance(recorded, str) else source.get("recorded_utc"),
    }


# --- in the header ----------------------------------------------------------------------------
def header_define(r: InputRange | None) -> str:
    """The line after ``#define PNEUMARC_WEIGHTS_FORMAT`` that turns the firmware's check on ('' for none)."""
    return f"#define {RANGE_DEFINE} 1\n" if r is not None else ""


def header_constants(r: InputRange | None) -> str:
    """The range's constants and their checks, after ``kReadoutWeightsHash`` ('' for none)."""
    if r is None:
        return ""
    return (
        "// The training inputs' range, clamped counts per sensor (shared/readout_format.md §8): a tick is flagged\n"
        "// readout_out_of_range while a count outside it is in the readout's window. Not part of the hash.\n"
        f"constexpr int16_t kReadoutRangeMinCounts[kReadoutSensorCount] = {{{', '.join(map(str, r.min_counts))}}};\n"
        f"constexpr int16_t kReadoutRangeMaxCounts[kReadoutSensorCount] = {{{', '.join(map(str, r.max_counts))}}};\n"
        "static_assert(sizeof(kReadoutRangeMinCounts) == 2 * kReadoutSensorCount &&\n"
        "                  sizeof(kReadoutRangeMaxCounts) == 2 * kReadoutSensorCount,\n"
        '              "one range per sensor");\n'
    )


def header_lines(r: InputRange | None, trials: Sequence[dict[str, Any]], wrap: Any) -> list[str]:
    """The banner's comment lines on the range and where it comes from; ``wrap(text, indent)`` makes ``//`` lines."""
    if r is None:
        return ["//", "// Training inputs: no range (readout_out_of_range is never set with this header)"]
    lines = ["//", "// Training inputs (shared/readout_format.md §8), which readout_out_of_range checks every tick:"]
    for line in provenance(trials):
        lines += wrap(f"  from:     {line}", " " * 12)
    if r.trained_min is not None and r.trained_max is not None:
        trained = ", ".join(
            f"P{s + 1} {a}..{b}" for s, a, b in zip(r.sensors, r.trained_min, r.trained_max, strict=True)
        )
        lines += wrap(f"  trained:  {trained} (clamped counts, every lag of every training sample)", " " * 12)
    lines += wrap(
        f"  margin:   max({MARGIN_MIN_COUNTS}, ceil(span / 4)) counts on each side of the trained range", " " * 12
    )
    lines += wrap(f"  checked:  {r.describe()}", " " * 12)
    return lines


def _comment_entries(text: str, key: str) -> list[str]:
    """The values of ``//   key:`` banner entries, continuation lines joined."""
    out: list[str] = []
    current: list[str] | None = None
    for line in text.splitlines():
        if not line.startswith("//"):
            break
        body = line[2:]
        m = re.match(r"\s{3}(\w+):\s+(.*)$", body)
        if m:
            current = [m[2].strip()] if m[1] == key else None
            if current is not None:
                out.append("")
        elif current is not None and body.startswith(" " * 13) and body.strip():
            current.append(body.strip())
        else:
            current = None
        if current is not None:
            out[-1] = " ".join(current)
    return out


def parse_header_range(
    text: str, code: str, sensors: Sequence[int], source: str
) -> tuple[InputRange | None, list[str]]:
    """The range constants of a header (``code``: its text without comments) and its ``from:`` lines;
    (None, lines) for a header without a range. PneumaError for a range that does not fit the sensors."""
    trials = _comment_entries(text, "from") or _comment_entries(text, "trial")  # `trial:`: a header from before §8
    if not re.search(rf"^\s*#\s*define\s+{RANGE_DEFINE}\b", code, re.M):
        return None, trials
    tables = []
    for name in ("kReadoutRangeMinCounts", "kReadoutRangeMaxCounts"):
        found = re.search(rf"\b{name}\s*\[[^=]*\]\s*=\s*\{{(.*?)\}}\s*;", code, re.S)
        if found is None:
            raise PneumaError(f"{source}: defines {RANGE_DEFINE} but has no {name}")
        tables.append([int(v) for v in re.findall(r"-?\d+", found[1])])
    lo, hi = tables
    if len(lo) != len(sensors) or len(hi) != len(sensors):
        raise PneumaError(
            f"{source}: expected {len(sensors)} range bounds (one per sensor), found {len(lo)} and {len(hi)}"
        )
    if any(not 0 <= a <= b <= COUNT_MAX for a, b in zip(lo, hi, strict=True)):
        raise PneumaError(f"{source}: range {lo}..{hi}: expected 0 <= min <= max <= {COUNT_MAX} per sensor")
    return InputRange(tuple(sensors), tuple(lo), tuple(hi)), trials
