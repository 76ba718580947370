"""The numbers behind ``host bench zero`` and ``gain``, on arrays: a straight line with its slope's
standard error (:func:`line_fit`), per-pouch zero statistics (:func:`analyse_zero`), the
least-squares counts -> psi fit of a reference-gauge run (:func:`fit_gain`), and their verdicts.
Limits and their sources: :mod:`pneumarc.bench.limits`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from pneumarc.bench import limits as L
from pneumarc.bench.report import Check, Limit, Verdict
from pneumarc.calibration import POUCHES, Calibration

POUCH_NAMES = tuple(f"P{i + 1}" for i in range(POUCHES))
MIN_ZERO_FRAMES = 3
"""A line and the SD about it need at least three fresh samples."""
MIN_LINEARITY_READINGS = 3
"""A line fits any two readings exactly: its residuals check the sensor's linearity from three on."""


def within(value: float, limit: Limit) -> Verdict:
    """PASS when ``|value|`` is at most the limit; FAIL when above it or not a number."""
    return "PASS" if math.isfinite(value) and abs(value) <= limit.value else "FAIL"


@dataclass(frozen=True)
class Line:
    """``y = slope * x + intercept`` by least squares; ``sd`` of the residuals (n - 2 degrees of
    freedom) and the slope's standard error ``slope_se``."""

    slope: float
    intercept: float
    sd: float
    slope_se: float


def line_fit(x: np.ndarray, y: np.ndarray) -> Line:
    """The least-squares line through ``(x, y)``; NaN everywhere with fewer than 3 points or one x."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = len(x)
    if n < 3 or np.ptp(x) == 0:
        return Line(math.nan, math.nan, math.nan, math.nan)
    dx = x - x.mean()
    sxx = float(dx @ dx)
    slope = float(dx @ (y - y.mean())) / sxx
    intercept = float(y.mean()) - slope * float(x.mean())
    r = y - (slope * x + intercept)
    sd = math.sqrt(float(r @ r) / (n - 2))
    return Line(slope, intercept, sd, sd / math.sqrt(sxx))


@dataclass(frozen=True)
class ZeroPouch:
    """One pouch's vented zero over the span, against the calibration in use (``fitted``: the
    board's fitted record; else the nominal line)."""

    pouch: str
    frames: int
    stale_frames: int
    mean_counts: float
    offset_counts: float
    offset_psi: float
    sd_counts: float
    sd_psi: float
    drift_psi_per_min: float
    drift_se_psi_per_min: float
    fitted: bool

    @property
    def offset_limit(self) -> Limit:
        return L.ZERO_OFFSET_FITTED if self.fitted else L.ZERO_OFFSET_NOMINAL


def analyse_zero(t_s: np.ndarray, counts: np.ndarray, stale: np.ndarray, calibration: Calibration) -> list[ZeroPouch]:
    """Per pouch, from ``counts`` (n, 5) at times ``t_s`` (n,) with ``stale`` (n, 5) True where a pouch
    repeated its last value: the mean, its offset from the calibration's zero (counts, psi), the SD
    about the drift line (counts, psi) and the drift (psi/min), over the fresh frames only."""
    t_s = np.asarray(t_s, dtype=float)
    counts = np.asarray(counts, dtype=float)
    stale = np.asarray(stale, dtype=bool)
    if counts.shape != (len(t_s), POUCHES) or stale.shape != counts.shape:
        raise ValueError(
            f"expected counts and stale of shape ({len(t_s)}, {POUCHES}), got {counts.shape}, {stale.shape}"
        )
    out = []
    for i, name in enumerate(POUCH_NAMES):
        fresh = ~stale[:, i]
        t, c = t_s[fresh], counts[fresh, i]
        offset, gain = calibration.channel(i)
        if len(c) >= MIN_ZERO_FRAMES:
            mean = float(c.mean())
            line = line_fit(t, c)
        else:
            mean = math.nan
            line = line_fit(t[:0], c[:0])
        out.append(
            ZeroPouch(
                pouch=name,
                frames=len(t_s),
                stale_frames=int(stale[:, i].sum()),
                mean_counts=mean,
                offset_counts=mean - offset,
                offset_psi=gain * (mean - offset),
                sd_counts=line.sd,
                sd_psi=gain * line.sd,
                drift_psi_per_min=gain * line.slope * 60.0,
                drift_se_psi_per_min=gain * line.slope_se * 60.0,
                fitted=bool(calibration.fitted[i]),
            )
        )
    return out


def stale_check(pouch: str, stale_frames: int, frames: int) -> Check:
    if stale_frames == 0:
        return Check(pouch, "stale frames", 0, "frames", "PASS", L.STALE)
    return Check(
        pouch,
        "stale frames",
        stale_frames,
        "frames",
        "FAIL",
        L.STALE,
        f"stale in {stale_frames} of {frames} frames: its ADS1115 read failed (the fault bits say which)",
    )


def zero_checks(pouches: Sequence[ZeroPouch], calibration_name: str) -> list[Check]:
    """The verdicts of :func:`analyse_zero`'s numbers; ``calibration_name`` says what the offsets are against."""
    checks = []
    for p in pouches:
        checks.append(stale_check(p.pouch, p.stale_frames, p.frames))
        against = f"the board's fit ({calibration_name})" if p.fitted else "nominal"
        if math.isnan(p.mean_counts):
            why = f"fewer than {MIN_ZERO_FRAMES} fresh frames"
            for quantity, unit, limit in (
                ("zero offset", "psi", p.offset_limit),
                ("noise SD", "psi", L.NOISE_SD),
                ("zero drift", "psi/min", L.DRIFT),
            ):
                checks.append(Check(p.pouch, quantity, math.nan, unit, "FAIL", limit, why))
            continue
        checks.append(
            Check(
                p.pouch,
                "zero offset",
                p.offset_psi,
                "psi",
                within(p.offset_psi, p.offset_limit),
                p.offset_limit,
                f"mean {p.mean_counts:.1f} counts, {p.offset_counts:+.1f} vs {against}",
            )
        )
        checks.append(
            Check(
                p.pouch,
                "noise SD",
                p.sd_psi,
                "psi",
                within(p.sd_psi, L.NOISE_SD),
                L.NOISE_SD,
                f"{p.sd_counts:.2f} counts",
            )
        )
        checks.append(
            Check(
                p.pouch,
                "zero drift",
                p.drift_psi_per_min,
                "psi/min",
                within(p.drift_psi_per_min, L.DRIFT),
                L.DRIFT,
                f"+/- {p.drift_se_psi_per_min:.2g} (standard error)",
            )
        )
    return checks


@dataclass(frozen=True)
class GainPoint:
    """One set point of a reference-gauge run: the gauge ``reading_psi`` and, per pouch, the mean
    counts over the fresh frames of the span (NaN with none), their SD and the stale frames."""

    set_psi: float
    reading_psi: float
    frames: int
    mean_counts: tuple[float, ...]
    sd_counts: tuple[float, ...]
    stale_frames: tuple[int, ...]


def average_point(set_psi: float, reading_psi: float, counts: np.ndarray, stale: np.ndarray) -> GainPoint:
    """A :class:`GainPoint` from ``counts`` (n, 5) and ``stale`` (n, 5)."""
    counts = np.asarray(counts, dtype=float)
    stale = np.asarray(stale, dtype=bool)
    means, sds = [], []
    for i in range(POUCHES):
        c = counts[~stale[:, i], i]
        means.append(float(c.mean()) if len(c) else math.nan)
        sds.append(float(c.std(ddof=1)) if len(c) > 1 else math.nan)
    return GainPoint(set_psi, reading_psi, len(counts), tuple(means), tuple(sds), tuple(int(s) for s in stale.sum(0)))


@dataclass(frozen=True)
class GainFit:
    """One pouch's least-squares line ``psi = gain * (counts - offset)`` through the set points."""

    pouch: str
    readings_psi: tuple[float, ...]
    counts: tuple[float, ...]
    gain_psi_per_count: float
    offset_counts: float
    residuals_psi: tuple[float, ...]

    @property
    def ok(self) -> bool:
        return math.isfinite(self.gain_psi_per_count) and self.gain_psi_per_count > 0

    @property
    def max_residual_psi(self) -> float:
        return max((abs(r) for r in self.residuals_psi), default=math.nan) if self.ok else math.nan

    @property
    def gain_error_pct(self) -> float:
        """The gain against the nominal 1.40625 mpsi per count, in percent."""
        return (self.gain_psi_per_count / L.NOMINAL_GAIN_PSI_PER_COUNT - 1.0) * 100.0

    @property
    def zero_vs_nominal_psi(self) -> float:
        """Where the fit puts 0 psi, read on the nominal line: the sensor's zero offset."""
        return L.NOMINAL_GAIN_PSI_PER_COUNT * (self.offset_counts - L.NOMINAL_OFFSET_COUNTS)


def fit_gain(pouch: str, readings_psi: Sequence[float], counts: Sequence[float]) -> GainFit:
    """The least-squares line of the readings on the counts (numpy's polyfit, degree 1); NaN gain
    and offset when fewer than two points have counts or the counts do not change."""
    r = np.asarray(readings_psi, dtype=float)
    c = np.asarray(counts, dtype=float)
    keep = np.isfinite(c) & np.isfinite(r)
    if keep.sum() < 2 or np.ptp(c[keep]) == 0:
        return GainFit(pouch, tuple(r.tolist()), tuple(c.tolist()), math.nan, math.nan, ())
    slope, intercept = np.polyfit(c[keep], r[keep], 1)
    residuals = r[keep] - (slope * c[keep] + intercept)
    return GainFit(
        pouch,
        tuple(r.tolist()),
        tuple(c.tolist()),
        float(slope),
        float(-intercept / slope) if slope != 0 else math.nan,
        tuple(float(v) for v in residuals),
    )


def distinct_readings(points: Sequence[GainPoint]) -> int:
    """How many different gauge readings (to a micro-psi) the set points have."""
    return len({round(p.reading_psi, 6) for p in points})


def gain_checks(points: Sequence[GainPoint], fits: Sequence[GainFit], stored: Calibration | None) -> list[Check]:
    """The verdicts of a reference-gauge run; ``stored``: the board's record, when it is fitted, for the notes."""
    checks = []
    distinct = distinct_readings(points)
    for i, fit in enumerate(fits):
        stale = sum(p.stale_frames[i] for p in points)
        checks.append(stale_check(fit.pouch, stale, sum(p.frames for p in points)))
        if not fit.ok:
            why = (
                "the counts did not rise with the readings"
                if math.isfinite(fit.gain_psi_per_count)
                else "no line: fewer than two set points with fresh counts, or counts that did not change"
            )
            for quantity, unit, limit in (
                ("gain error", "%", L.GAIN_ERROR),
                ("fitted zero", "psi", L.ZERO_OFFSET_NOMINAL),
                ("fit residual", "psi", L.FIT_RESIDUAL),
            ):
                checks.append(Check(fit.pouch, quantity, math.nan, unit, "FAIL", limit, why))
            continue
        note = f"{fit.gain_psi_per_count * 1e3:.5f} mpsi/count"
        if stored is not None and stored.fitted[i]:
            stored_gain = stored.channel(i)[1]
            note += f"; {(fit.gain_psi_per_count / stored_gain - 1) * 100:+.2f} % vs the stored fit"
        checks.append(
            Check(
                fit.pouch,
                "gain error",
                fit.gain_error_pct,
                "%",
                within(fit.gain_error_pct, L.GAIN_ERROR),
                L.GAIN_ERROR,
                note,
            )
        )
        checks.append(
            Check(
                fit.pouch,
                "fitted zero",
                fit.zero_vs_nominal_psi,
                "psi",
                within(fit.zero_vs_nominal_psi, L.ZERO_OFFSET_NOMINAL),
                L.ZERO_OFFSET_NOMINAL,
                f"offset {fit.offset_counts:.1f} counts (nominal {L.NOMINAL_OFFSET_COUNTS:.1f})",
            )
        )
        if distinct < MIN_LINEARITY_READINGS:
            checks.append(
                Check(
                    fit.pouch,
                    "fit residual",
                    fit.max_residual_psi,
                    "psi",
                    "SKIP",
                    L.FIT_RESIDUAL,
                    "two readings fit any line",
                )
            )
        else:
            checks.append(
                Check(
                    fit.pouch,
                    "fit residual",
                    fit.max_residual_psi,
                    "psi",
                    within(fit.max_residual_psi, L.FIT_RESIDUAL),
                    L.FIT_RESIDUAL,
                    f"max |r| of {len(fit.residuals_psi)} points",
                )
            )
    return checks


def fitted_calibration(base: Calibration, fits: Sequence[GainFit], source: str) -> Calibration:
    """``base`` with each pouch that has a line set to its fit (``fitted`` True), named ``source``."""
    cal = base
    for i, fit in enumerate(fits):
        if fit.ok:
            cal = cal.with_channel(i, fit.offset_counts, fit.gain_psi_per_count)
    return replace(cal, source=source)
