"""Mocap onto another clock's sample times (the telemetry ticks), and never across a gap:
:func:`resample` (the rules are there); :func:`collapse_repeats` finds the frames of a log that
samples mocap faster than it streams.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pneumarc.errors import PneumaError
from pneumarc.mocap.angle import series_bending_angle_deg
from pneumarc.mocap.frames import BodyKey, MocapSeries

DEFAULT_MAX_GAP_S = 0.1


def _check_times(t: np.ndarray, what: str) -> None:
    if t.ndim != 1:
        raise PneumaError(f"{what}: expected a 1-D array of times, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise PneumaError(f"{what}: {int(np.sum(~np.isfinite(t)))} times are not finite")
    step = np.diff(t)
    if np.any(step <= 0):
        k = int(np.argmax(step <= 0))
        raise PneumaError(f"{what}: times must increase, but sample {k + 1} ({t[k + 1]:.6f} s) follows {t[k]:.6f} s")


def bracket(
    t: ArrayLike,
    valid: ArrayLike,
    target: ArrayLike,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For samples at increasing times ``t`` (N) of which ``valid`` (N, bool) count, and target
    times ``target`` (M): ``(i, j, w, ok)``, the bracketing samples' indices into ``t``, the
    weight of ``j`` (0..1) and whether the target is valid (see :func:`resample`)."""
    t = np.asarray(t, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    target = np.asarray(target, dtype=float)
    _check_times(t, "mocap samples")
    if valid.shape != t.shape:
        raise PneumaError(f"valid: expected shape {t.shape} (one flag per sample), got {valid.shape}")
    if not max_gap_s > 0:
        raise PneumaError(f"max_gap_s must be a positive number of seconds, got {max_gap_s}")
    where = np.flatnonzero(valid)
    tv = t[where]
    m = target.shape
    i = np.zeros(m, np.int64)
    j = np.zeros(m, np.int64)
    w = np.zeros(m)
    ok = np.zeros(m, bool)
    if len(tv) == 0:
        return i, j, w, ok
    hi = np.searchsorted(tv, target, side="left")  # first valid sample at or after the target
    lo = np.searchsorted(tv, target, side="right") - 1  # last valid sample at or before it
    inside = (lo >= 0) & (hi < len(tv)) & np.isfinite(target)
    lo_c = np.clip(lo, 0, len(tv) - 1)
    hi_c = np.clip(hi, 0, len(tv) - 1)
    span = tv[hi_c] - tv[lo_c]
    ok = inside & (span <= max_gap_s)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(ok & (span > 0), (target - tv[lo_c]) / np.where(span > 0, span, 1.0), 0.0)
    return where[lo_c], where[hi_c], w, ok


def interpolate(
    t: ArrayLike, values: ArrayLike, valid: ArrayLike, target: ArrayLike, max_gap_s: float = DEFAULT_MAX_GAP_S
) -> tuple[np.ndarray, np.ndarray]:
    """``values`` (N, ...) at times ``t`` linearly interpolated at ``target`` (M) from valid
    samples only: ``(out (M, ...), ok (M,))``, NaN where not ok."""
    values = np.asarray(values, dtype=float)
    i, j, w, ok = bracket(t, valid, target, max_gap_s)
    if len(values) != len(np.asarray(t)):
        raise PneumaError(f"values: expected {len(np.asarray(t))} samples (one per time), got {len(values)}")
    ww = w.reshape(w.shape + (1,) * (values.ndim - 1))
    out = values[i] * (1.0 - ww) + values[j] * ww if len(values) else np.full(w.shape + values.shape[1:], np.nan)
    keep = ok.reshape(ok.shape + (1,) * (values.ndim - 1))
    return np.where(keep, out, np.nan), ok


def nlerp(
    t: ArrayLike, quats: ArrayLike, valid: ArrayLike, target: ArrayLike, max_gap_s: float = DEFAULT_MAX_GAP_S
) -> tuple[np.ndarray, np.ndarray]:
    """Quaternions (N, 4) at ``t`` interpolated at ``target`` by nlerp: ``(out (M, 4), ok)``."""
    q = np.asarray(quats, dtype=float)
    i, j, w, ok = bracket(t, valid, target, max_gap_s)
    if len(q) == 0:
        return np.full(w.shape + (4,), np.nan), ok
    a, b = q[i], q[j]
    b = np.where((np.sum(a * b, axis=-1) < 0)[..., None], -b, b)
    mix = a * (1.0 - w[..., None]) + b * w[..., None]
    norm = np.linalg.norm(mix, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = mix / norm
    return np.where(ok[..., None], out, np.nan), ok


@dataclass(frozen=True)
class ResampledMocap:
    """Mocap at the target times (M of them), bodies in the order of ``ids``."""

    time_s: np.ndarray
    theta_deg: np.ndarray
    """Eq. 3 between the two angle bodies; NaN where ``mocap_valid`` is 0."""
    mocap_valid: np.ndarray
    """uint8: 1 where ``theta_deg`` is valid, 0 where it is NaN."""
    ids: tuple[int, ...]
    names: tuple[str, ...]
    position_m: np.ndarray
    """(M, B, 3); NaN where ``body_valid`` is False."""
    orientation_xyzw: np.ndarray
    """(M, B, 4); NaN where ``body_valid`` is False."""
    body_valid: np.ndarray
    """(M, B) bool: the body's own samples bracket the target within ``max_gap_s``."""


def resample(
    series: MocapSeries,
    target_s: ArrayLike,
    *,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
    reference: BodyKey = 1,
    tip: BodyKey = 3,
) -> ResampledMocap:
    """``series`` at the times ``target_s`` (on the mocap clock), with the bending angle between
    ``reference`` and ``tip`` (ids or names).

    The target times must already be on the mocap clock. For each target time ``t`` the valid
    samples that bracket it are the last at or before ``t`` and the first at or after it; a target
    is valid when both exist and lie at most ``max_gap_s`` apart (a target on a valid sample is
    valid). Invalid targets get NaN and ``mocap_valid = 0``: before the first sample, after the
    last, and inside any gap longer than ``max_gap_s``. A sample is valid where the bodies it
    concerns are tracked (and finite), so untracked frames make gaps like missing ones.

    Between the bracketing samples ``theta`` and positions are interpolated linearly, and
    quaternions by normalised linear interpolation (nlerp: the second one negated when their dot
    product is negative, so the shorter arc is taken). Over one mocap period nlerp is within a
    hair of slerp and needs no special case for equal quaternions. ``theta`` is interpolated as
    an angle (it is not recomputed from interpolated quaternions).
    """
    target = np.asarray(target_s, dtype=float)
    if target.ndim != 1:
        raise PneumaError(f"target times: expected a 1-D array, got shape {target.shape}")
    t = series.time_s
    theta = series_bending_angle_deg(series, reference, tip)
    theta_out, theta_ok = interpolate(t, theta, np.isfinite(theta), target, max_gap_s)
    b = len(series.ids)
    pos = np.full((len(target), b, 3), np.nan)
    quat = np.full((len(target), b, 4), np.nan)
    body_ok = np.zeros((len(target), b), bool)
    for k in range(b):
        p, q = series.position_m[:, k], series.orientation_xyzw[:, k]
        valid = series.tracked[:, k] & np.all(np.isfinite(p), axis=-1) & np.all(np.isfinite(q), axis=-1)
        pos[:, k], body_ok[:, k] = interpolate(t, p, valid, target, max_gap_s)
        quat[:, k], _ = nlerp(t, q, valid, target, max_gap_s)
    return ResampledMocap(target, theta_out, theta_ok.astype(np.uint8), series.ids, series.names, pos, quat, body_ok)


def collapse_repeats(time_s: ArrayLike, values: ArrayLike, *, max_hold_s: float | None = None) -> np.ndarray:
    """A mask (N, bool) keeping the first sample of each run of identical rows of ``values``
    (N, ...); NaN equals NaN. Use it on every mocap column of a log at once.

    A real stream never repeats every value exactly (a body at rest still moves in the last
    digits), so by default a run is one frame however long it lasts, and a stalled stream
    becomes a gap that :func:`resample` will not bridge. For noiseless data (a simulation at
    rest) ``max_hold_s`` keeps a sample of a run every ``max_hold_s`` seconds instead.
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(values, dtype=float)
    _check_times(t, "log times")
    if len(v) != len(t):
        raise PneumaError(f"values: expected {len(t)} rows (one per time), got {len(v)}")
    if max_hold_s is not None and not max_hold_s > 0:
        raise PneumaError(f"max_hold_s must be a positive number of seconds or None, got {max_hold_s}")
    flat = v.reshape(len(v), -1)
    same = np.zeros(len(v), bool)
    if len(v) > 1:
        a, b = flat[1:], flat[:-1]
        same[1:] = np.all((a == b) | (np.isnan(a) & np.isnan(b)), axis=1)
    keep = ~same
    if max_hold_s is not None:
        start = t[0] if len(t) else 0.0
        for k in range(len(t)):
            if keep[k] or t[k] - start >= max_hold_s:
                keep[k] = True
                start = t[k]
    return keep
