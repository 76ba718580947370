"""Helpers of the ``host train`` tests (this module has no tests of its own).

- :func:`write_synthetic`: a synthetic trial file (``pneumarc.train.synthetic``) in a folder;
- :func:`reference_pipeline`: the paper's pipeline written out independently with pandas and
  scikit-learn, from the CSV as pandas reads it, to check ``pneumarc.train.train`` against;
- :func:`compile_readout`: g++ on the firmware's readout.cpp against a weights header in a folder
  that is searched before firmware/include.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from sklearn.linear_model import Ridge
from sklearn.preprocessing import StandardScaler

from pneumarc.train.synthetic import synthetic_trial, write_trial

REPO = Path(__file__).resolve().parents[2]
CORE = REPO / "firmware" / "lib" / "pneumarc_core" / "src"


def write_synthetic(folder: Path, name: str, seconds: float = 60.0, rng: int = 0, **kwargs: float) -> Path:
    """Writes a synthetic trial ``folder/name`` and returns its path without suffix."""
    path = folder / name
    write_trial(path, synthetic_trial(path, seconds, rng, **kwargs))
    return path


@dataclass
class Reference:
    nmse_train: float
    nmse_test: float
    coef: np.ndarray  # standardised, lag-major
    intercept: float
    theta_test: np.ndarray
    theta_hat_test: np.ndarray
    windows_test: np.ndarray  # (n, m, L) of the signal, for a fixed-point check
    samples_train: int


def reference_pipeline(
    trials: Sequence[Path],
    pouches: Sequence[int],
    lags: int = 20,
    alpha: float = 0.01,
    column: str = "count_{}",
    margin_s: float = 10.0,
    ticks_us: float | None = 10_000,
) -> Reference:
    """The paper's Sec. 3 with pandas: per trial, drop the first and last ``margin_s`` (t - t0 in
    [margin, t_end - margin]), lag the pouch columns with DataFrame.shift (lag-major columns), drop
    rows with a missing lag, a missing or invalid θ, or (``ticks_us``: rows are firmware ticks) a
    step of device_time_us other than one tick inside the window, split the first
    floor(0.7 n) rows off for training; then StandardScaler + Ridge(alpha) on all the training rows.
    NMSE as Eq. 8: Σ(θ - θ̂)² / Σ(θ - mean θ)² over the test rows of every trial together."""
    xs_train, ys_train, xs_test, ys_test = [], [], [], []
    for trial in trials:
        df = pd.read_csv(f"{trial}.csv")
        t = df["t_s"] - df["t_s"].iloc[0]
        df = df[(t >= margin_s) & (t <= t.iloc[-1] - margin_s)].reset_index(drop=True)
        signal = df[[column.format(p) for p in pouches]]
        if column.startswith("count"):
            signal = signal.clip(0, 32767)
        lagged = pd.concat({k: signal.shift(k) for k in range(lags)}, axis=1)  # columns (lag, pouch): lag-major
        theta = df["theta_deg"].where(df["mocap_valid"] == 1) if "mocap_valid" in df else df["theta_deg"]
        ok = lagged.notna().all(axis=1) & theta.notna()
        if ticks_us and df["device_time_us"].notna().all() and lags > 1:
            step_ok = (df["device_time_us"].diff() == ticks_us).astype(float)
            ok &= step_ok.rolling(lags - 1).min() == 1  # the last L-1 steps into this row are all one tick
        x, y = lagged[ok].to_numpy(), theta[ok].to_numpy()
        n_train = len(y) * 7 // 10
        xs_train.append(x[:n_train])
        ys_train.append(y[:n_train])
        xs_test.append(x[n_train:])
        ys_test.append(y[n_train:])
    x_train, y_train = np.vstack(xs_train), np.concatenate(ys_train)
    x_test, y_test = np.vstack(xs_test), np.concatenate(ys_test)
    scaler = StandardScaler().fit(x_train)
    ridge = Ridge(alpha=alpha).fit(scaler.transform(x_train), y_train)
    hat_train = ridge.predict(scaler.transform(x_train))
    hat_test = ridge.predict(scaler.transform(x_test))

    def eq8(y: np.ndarray, hat: np.ndarray) -> float:
        return float(np.sum((y - hat) ** 2) / np.sum((y - y.mean()) ** 2))

    m = len(pouches)
    windows = x_test.reshape(len(x_test), lags, m).transpose(0, 2, 1)
    return Reference(
        eq8(y_train, hat_train),
        eq8(y_test, hat_test),
        ridge.coef_,
        float(ridge.intercept_),
        y_test,
        hat_test,
        windows,
        len(y_train),
    )


def compile_readout(include: Path, extra: Sequence[str] = ()) -> subprocess.CompletedProcess:
    """g++ -fsyntax-only of readout.cpp with ``include`` searched first for readout_weights.h."""
    gxx = shutil.which("g++")
    assert gxx, "g++ is needed (tools/setup.sh installs it)"
    cmd = [
        gxx,
        "-std=gnu++14",
        "-fsyntax-only",
        "-Wall",
        "-Wextra",
        "-Werror",
        f"-I{include}",
        f"-I{CORE}",
        f"-I{REPO / 'firmware' / 'include'}",
        *extra,
        str(CORE / "readout.cpp"),
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)
