"""Synthetic trials for the benchmark and the tests: a toy five-pouch reservoir, no twin needed
(:func:`synthetic_trial`, :func:`synthetic_ticks`). It stands in for data in timing and plumbing
tests only; no number it gives says anything about the arm.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pneumarc.calibration import Calibration
from pneumarc.trial import Trial, TrialPaths, TrialWriter

TICK_S = 0.01


def _rng(rng: int | np.random.Generator | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def synthetic_ticks(
    seconds: float = 200.0,
    rng: int | np.random.Generator | None = None,
    *,
    arm: int = 0,
    p0_psi: float = 2.0,
    pmax_psi: float = 10.0,
    period_s: float = 10.0,
) -> dict[str, np.ndarray]:
    """The tick columns of one synthetic trial. ``arm`` seeds the reservoir's
    gains, time constants and θ map (the same arm for every trial that passes the same one);
    ``rng`` the noise.

    :func:`synthetic_trial` makes a :class:`pneumarc.trial.Trial` of them in memory (or writes one
    with :func:`write_trial`) with the columns ``host train`` reads: ``t_s``, ``seq``, ``count_1..5``
    (ADS1115 counts at ±6.144 V, the nominal 0.5-4.5 V transducer), ``p1..p5_psi``, ``theta_deg``
    and ``mocap_valid``. The pouches low-pass the paper's circular excitation (Eq. 4, three phases)
    with different gains and time constants; θ is a smooth function of the recent pouch pressures
    plus noise, so a linear readout over lags fits it well but not perfectly.
    """
    g = _rng(rng)
    a_rng = np.random.default_rng(arm)
    n = int(round(seconds / TICK_S))
    t = np.arange(n) * TICK_S
    phases = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    u = pmax_psi / 2 * (1 + np.sin(2 * np.pi * t[:, None] / period_s + phases))  # (n, 3), Eq. 4
    mix = a_rng.uniform(0.05, 0.4, size=(3, 5))
    tau = a_rng.uniform(0.05, 0.6, size=5)  # s
    drive = u @ mix
    psi = np.empty((n, 5))
    state = np.full(5, p0_psi)
    a = np.exp(-TICK_S / tau)
    for j in range(n):  # first-order lag per pouch
        state = a * state + (1 - a) * (p0_psi + drive[j])
        psi[j] = state
    psi += g.normal(0, 0.003, size=psi.shape)
    cal = Calibration.nominal(0)
    offset = np.asarray(cal.sensor_offset_counts)
    gain = np.asarray(cal.sensor_gain_psi_per_count)
    counts = np.round(offset + psi / gain)
    psi = (counts - offset) * gain  # what a recorder would write: psi from the counts
    shape = a_rng.normal(0, 1, size=5)
    delayed = np.vstack([psi[:8], psi[:-8]])  # θ lags the pressures by 80 ms
    theta = 5 + 1.5 * (delayed - p0_psi) @ shape + 0.05 * ((psi - p0_psi) @ shape) ** 2
    theta += g.normal(0, 0.3, size=n)
    ticks = {
        "t_s": t,
        "device_time_us": np.round(t * 1e6),
        "seq": (np.arange(n) + np.arange(n) // 100) % 65536.0,
        **{f"count_{i + 1}": counts[:, i] for i in range(5)},
        **{f"p{i + 1}_psi": psi[:, i] for i in range(5)},
        "theta_deg": theta,
        "mocap_valid": np.ones(n),
    }
    return ticks


def synthetic_trial(
    name: str | os.PathLike[str] = "synthetic",
    seconds: float = 200.0,
    rng: int | np.random.Generator | None = None,
    *,
    arm: int = 0,
    **kwargs: float,
) -> Trial:
    """A synthetic trial in memory, named ``name`` (nothing is written); ``arm`` and the keywords
    (``p0_psi``, ``pmax_psi``, ``period_s``) are :func:`synthetic_ticks`'s."""
    ticks = synthetic_ticks(seconds, rng, arm=arm, **kwargs)
    meta = {
        "format": "pneumarc-trial",
        "format_version": 1,
        "complete": True,
        "source": {"kind": "synthetic"},
        "calibration": Calibration.nominal(0).to_dict(),
    }
    return Trial(TrialPaths.of(name), meta, ticks, {})


def write_trial(path: str | os.PathLike[str], trial: Trial, overwrite: bool = False) -> Path:
    """Writes ``trial`` as a trial file (``shared/trial_format.md``) at ``path``; returns NAME.csv."""
    meta = {k: v for k, v in trial.meta.items() if k not in ("format", "format_version", "complete")}
    w = TrialWriter(path, meta, overwrite=overwrite, flush_every_s=1e9)
    names = list(trial.ticks)
    columns = [trial.ticks[k] for k in names]
    for j in range(len(trial)):
        w.write_tick({k: (None if not np.isfinite(c[j]) else c[j]) for k, c in zip(names, columns, strict=True)})
    w.close(True, "done")
    return w.paths.csv
