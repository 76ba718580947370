"""From trial files to the paper's training samples (Sec. 3.1), trial by trial; the rules (margins,
signals, target, tapped delay, split) are :func:`trial_samples`'s.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.train.fixed import COUNT_MAX, INT16_MAX, INT16_MIN
from pneumarc.trial import Trial, integrity_problem, read_trial

MARGIN_S = 10.0  # the paper: the first and last 10 s of every trial are discarded
TRAIN_NUM, TRAIN_DEN = 7, 10  # chronological 70/30 split: the first floor(7 n / 10) samples train
INPUTS = ("auto", "counts", "psi")
DEFAULT_TICK_HZ = 100  # the firmware's default tick rate, when a trial's metadata does not say


@dataclass(frozen=True)
class TrialSamples:
    """One trial's samples for one choice of sensors, lags and input.

    ``signals`` holds the kept rows of the selected pouches (clamped counts or psi), ``idx`` the
    kept row of each sample's newest lag, ``theta`` its target; the first ``n_train`` samples
    train. The features are materialised only on demand: :meth:`features` (lag-major, Eq. 6)
    and :meth:`windows` (the firmware's (m, L) layout), from a strided view of ``signals``.
    """

    name: str
    signals: np.ndarray
    idx: np.ndarray
    theta: np.ndarray
    n_train: int
    lags: int
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.theta)

    @property
    def m(self) -> int:
        return self.signals.shape[1]

    @property
    def n_test(self) -> int:
        return self.n - self.n_train

    def _lag_major(self) -> np.ndarray:
        """A view (T - L + 1, L, m): [j, k, i] = signals[j + L - 1 - k, i], the window ending at row j + L - 1."""
        v = np.lib.stride_tricks.sliding_window_view(self.signals, self.lags, axis=0)  # [j, i, l] = S[j + l, i]
        return v[:, :, ::-1].transpose(0, 2, 1)

    def _part(self, part: str) -> np.ndarray:
        if part == "train":
            return self.idx[: self.n_train]
        if part == "test":
            return self.idx[self.n_train :]
        if part == "all":
            return self.idx
        raise ValueError(f"part {part!r}: expected train, test or all")

    def features(self, part: str = "all", out: np.ndarray | None = None) -> np.ndarray:
        """The samples of ``part`` (``train``, ``test``, ``all``) as (n, L*m) features, lag-major:
        column ``k*m + i`` is sensor i, k ticks before the sample. Written into ``out`` if given."""
        rows = self._part(part) - (self.lags - 1)
        shape = (len(rows), self.lags, self.m)
        if out is not None:
            np.take(self._lag_major(), rows, axis=0, out=out.reshape(shape))
            return out
        return np.take(self._lag_major(), rows, axis=0).reshape(len(rows), self.lags * self.m)

    def windows(self, part: str = "all") -> np.ndarray:
        """The samples of ``part`` as (n, m, L): ``[s, i, k]`` is sensor i, k ticks before sample s."""
        return self.features(part).reshape(-1, self.lags, self.m).transpose(0, 2, 1)

    def targets(self, part: str = "all") -> np.ndarray:
        """θ (deg) of the samples of ``part``."""
        return {"train": self.theta[: self.n_train], "test": self.theta[self.n_train :], "all": self.theta}[part]


def trial_name(trial: Trial) -> str:
    """The trial's name as the user gave it (its path without .csv), POSIX slashes."""
    return Path(os.path.normpath(trial.paths.csv.with_suffix(""))).as_posix()


def resolve_trials(
    trials: Sequence[Trial | str | os.PathLike[str]],
    *,
    allow_incomplete: bool = False,
    warn: Callable[[str], None] | None = None,
) -> list[Trial]:
    """Trials as given, each path read with :func:`pneumarc.trial.read_trial` (in the order given).

    A trial read here that cannot be trusted whole (:func:`pneumarc.trial.integrity_problem`) is
    refused unless ``allow_incomplete`` (a :class:`Trial` given is the caller's to vouch for);
    ``warn`` hears that, and each trial's recorded data-sanity findings."""
    if not trials:
        raise PneumaError("give at least one trial to train on")
    out = [t if isinstance(t, Trial) else read_trial(t) for t in trials]
    for given, t in zip(trials, out, strict=True):
        problem = None if isinstance(given, Trial) else integrity_problem(t)
        if problem and not allow_incomplete:
            raise PneumaError(f"{problem}. To use it anyway: --allow-incomplete")
        if warn is not None:
            if problem:
                warn(f"warning: {problem} (used anyway: --allow-incomplete)")
            for finding in sanity_findings(t):
                warn(f"warning: {trial_name(t)}: {finding}")
    return out


def sanity_findings(trial: Trial) -> list[str]:
    """The data-sanity findings ``host import`` recorded in the trial's metadata (``sanity``), as lines."""
    found = trial.meta.get("sanity")
    if not isinstance(found, list):
        return []
    out = []
    for f in found:
        if isinstance(f, dict) and f.get("message"):
            out.append(str(f["message"]))
        elif isinstance(f, str):
            out.append(f)
    return out


def _column(trial: Trial, name: str) -> np.ndarray | None:
    v = trial.ticks.get(name)
    return None if v is None else np.asarray(v, dtype=float)


def has_counts(trial: Trial, sensors: Sequence[int]) -> bool:
    """True when every selected pouch has a count column with at least one value."""
    cols = [_column(trial, f"count_{s + 1}") for s in sensors]
    return all(c is not None and np.isfinite(c).any() for c in cols)


def choose_input(trials: Sequence[Trial], sensors: Sequence[int], requested: str = "auto") -> str:
    """``counts`` or ``psi``. ``auto``: counts when every trial has them for the selected pouches
    (recorded trials), psi otherwise (imported lab logs carry pressures only)."""
    if requested not in INPUTS:
        raise PneumaError(f"--input {requested!r}: expected one of {', '.join(INPUTS)}")
    with_counts = [has_counts(t, sensors) for t in trials]
    if requested == "counts" and not all(with_counts):
        bad = trial_name(trials[with_counts.index(False)])
        raise PneumaError(
            f"{bad}: no ADC counts for pouches {_pouches(sensors)} (an imported log?): train on --input psi"
        )
    if requested == "auto":
        requested = "counts" if all(with_counts) else "psi"
    if requested == "psi":
        for t in trials:
            missing = [f"p{s + 1}_psi" for s in sensors if _column(t, f"p{s + 1}_psi") is None]
            if missing:
                raise PneumaError(f"{trial_name(t)}: no column {missing[0]}")
    return requested


def _pouches(sensors: Sequence[int]) -> str:
    return ",".join(f"P{s + 1}" for s in sensors)


def _kept_rows(name: str, t_s: np.ndarray | None, margin_s: float) -> np.ndarray:
    if t_s is None or len(t_s) == 0:
        raise PneumaError(f"{name}: no rows (or no t_s column)")
    if not np.all(np.isfinite(t_s)):
        raise PneumaError(f"{name}: t_s has {int(np.sum(~np.isfinite(t_s)))} missing or infinite values")
    if len(t_s) > 1 and not np.all(np.diff(t_s) > 0):
        row = int(np.flatnonzero(np.diff(t_s) <= 0)[0]) + 1
        raise PneumaError(f"{name}: t_s does not increase at row {row} ({t_s[row - 1]:g} s then {t_s[row]:g} s)")
    t_rel = t_s - t_s[0]
    if t_rel[-1] <= 2 * margin_s:
        raise PneumaError(f"{name} lasts {t_rel[-1]:.2f} s: no longer than the {margin_s:g} s discarded at each end")
    return np.flatnonzero((t_rel >= margin_s) & (t_rel <= t_rel[-1] - margin_s))


def _signals(
    trial: Trial, name: str, sensors: Sequence[int], source: str, kept: np.ndarray, info: dict[str, Any]
) -> np.ndarray:
    columns = [f"count_{s + 1}" if source == "counts" else f"p{s + 1}_psi" for s in sensors]
    out = np.empty((len(kept), len(sensors)), dtype=float)
    clipped = 0
    for i, col in enumerate(columns):
        v = _column(trial, col)
        if v is None:
            raise PneumaError(f"{name}: no column {col}")
        v = v[kept]
        bad = ~np.isfinite(v)
        if bad.any():
            row = int(kept[np.flatnonzero(bad)[0]])
            kind = "NaN" if np.isnan(v[bad][0]) else "infinite"
            raise PneumaError(
                f"{name}: {col} has {int(bad.sum())} missing or infinite values in the rows kept "
                f"after the margins (the first, {kind}, at row {row}, t_s = "
                f"{trial.ticks['t_s'][row]:.3f} s)"
            )
        if source == "counts":
            if np.any(v != np.round(v)) or v.min() < INT16_MIN or v.max() > INT16_MAX:
                raise PneumaError(f"{name}: {col} holds values that are not ADS1115 counts (int16)")
            clipped += int(np.sum((v < 0) | (v > COUNT_MAX)))
            v = np.clip(v, 0, COUNT_MAX)  # the firmware's clamp before centring
        out[:, i] = v
    info["clamped_counts"] = clipped
    return out


def _target(trial: Trial, name: str, kept: np.ndarray) -> np.ndarray:
    theta = _column(trial, "theta_deg")
    if theta is None:
        raise PneumaError(f"{name}: no theta_deg column (no mocap ground truth to train on)")
    theta = theta[kept]
    if np.any(np.isinf(theta)):
        raise PneumaError(f"{name}: theta_deg has infinite values")
    valid = np.isfinite(theta)
    mocap_valid = _column(trial, "mocap_valid")
    if mocap_valid is not None:
        valid &= mocap_valid[kept] == 1
    return np.where(valid, theta, np.nan)


def tick_period_us(trial: Trial) -> float | None:
    """The firmware's tick period when the trial's rows are firmware ticks (a recorded trial: its
    ``device_time_us`` is the tick grid), else None (an imported log's clock is the logging PC's)."""
    source = trial.meta.get("source")
    if isinstance(source, dict) and source.get("kind") == "import":
        return None
    firmware = trial.meta.get("firmware")
    tick_hz = firmware.get("tick_hz") if isinstance(firmware, dict) else None
    return 1e6 / float(tick_hz) if tick_hz else 1e6 / DEFAULT_TICK_HZ


def _breaks(trial: Trial, kept: np.ndarray) -> np.ndarray:
    """brk[j] is True when kept row j is not the firmware tick right after kept row j-1: a telemetry
    frame lost on the link (or a skipped tick slot) between them. Found from ``device_time_us``,
    the tick grid; not from ``seq``, which counts every frame the firmware sends (stats, acks and
    events too), so it skips numbers between two telemetry frames that follow each other."""
    brk = np.zeros(len(kept), dtype=bool)
    period = tick_period_us(trial)
    t_us = _column(trial, "device_time_us")
    if period is None or t_us is None or not np.all(np.isfinite(t_us[kept])):
        return brk  # an imported log: rows are taken as consecutive, as the paper's pipeline takes them
    brk[1:] = np.abs(np.diff(t_us[kept]) - period) > period / 2
    return brk


def trial_samples(
    trial: Trial, sensors: Sequence[int], lags: int, source: str, margin_s: float = MARGIN_S
) -> TrialSamples:
    """The samples of one trial (steps 1-5 below); PneumaError when there are none.

    In this order:

    1. **Margins.** With ``t_rel = t_s - t_s[0]``, the rows with ``margin <= t_rel <= t_rel[-1] - margin``
       are kept (the paper discards the first and last 10 s); nothing outside them is used, not even
       as a lag. A trial no longer than the two margins is an error.
    2. **Signals.** The selected pouches' columns: raw ADS1115 counts (``count_N``), clamped to
       0..32767 as the firmware clamps them before centring, or pressures (``pN_psi``) for a trial
       without counts (an imported lab log). A NaN or infinite value in a kept row of a selected
       column is an error: the readout needs every lag of every sample.
    3. **Target.** ``theta_deg``. A row without valid mocap (``theta_deg`` empty, i.e. NaN, or
       ``mocap_valid`` = 0) is no target: its sample is dropped, but its pressures still serve as
       the lags of later samples (the firmware samples them whatever the mocap does). An infinite
       θ is an error.
    4. **Tapped delay.** Sample ``t`` is ``x(t) = [S(t), S(t-1), ..., S(t-L+1)]`` (Eq. 6, lag-major:
       the m selected pouches at lag 0, then at lag 1, ...). It exists when all L rows are kept rows
       and, for a trial of firmware ticks (not an imported log), they are consecutive ticks by
       ``device_time_us`` (a telemetry frame lost on the link would shift every older lag by a
       tick); the first L-1 kept rows have no sample.
    5. **Split.** Chronological: the first ``floor(0.7 n)`` of the trial's n samples train, the rest
       test. Several trials are each split on their own, then concatenated.
    """
    name = trial_name(trial)
    info: dict[str, Any] = {"rows": len(trial)}
    kept = _kept_rows(name, _column(trial, "t_s"), margin_s)
    info["kept_rows"] = len(kept)
    if len(kept) < lags:
        raise PneumaError(
            f"{name}: {len(kept)} rows left after the {margin_s:g} s margins, fewer than the {lags} lags of one sample"
        )
    signals = _signals(trial, name, sensors, source, kept, info)
    theta = _target(trial, name, kept)
    brk = _breaks(trial, kept)
    # sample at kept row t needs rows t-L+1..t, no break after the first of them, and a target
    breaks_before = np.concatenate([[0], np.cumsum(brk)])  # breaks_before[j] = number of breaks in rows < j
    t = np.arange(lags - 1, len(kept))
    whole = breaks_before[t + 1] - breaks_before[t - lags + 2] == 0
    has_target = np.isfinite(theta[t])
    info["no_target"] = int(np.sum(~has_target))
    info["frame_gaps"] = int(brk.sum())
    info["window_broken"] = int(np.sum(has_target & ~whole))
    t = t[whole & has_target]
    n = len(t)
    if n < 4:
        raise PneumaError(
            f"{name}: only {n} samples with a valid target and {lags} whole lags "
            f"({info['no_target']} rows without valid mocap): too few to train and test"
        )
    return TrialSamples(name, np.ascontiguousarray(signals), t, theta[t], n * TRAIN_NUM // TRAIN_DEN, lags, info)
