"""The full loop on the virtual rig, through the real commands, in one test.

``tools/full_loop.py`` runs ``host sim --speed 3`` and then, as a user would, ``host record`` (60 s
of the paper's circular waveform), ``host train``, ``host flash --port socket://...`` into the
simulated board, and ``host record`` again (40 s) with the new weights on the chip. This test then
reads the second trial and the model as a user would, with pandas and json (not pneumarc), and
works out the paper's NMSE (Eq. 8) against the mocap θ of

- the host's float model, from model.json's numbers: θ̂ = intercept + Σ coef · (x − mean) / scale
  over the lag-major features x = [S(t), ..., S(t−19)] of the clamped counts;
- the θ̂ the chip streamed (``theta_hat_deg``) on the same ticks,

over the ticks the paper keeps (10 s dropped at each end, valid mocap, 20 whole lags). The
on-chip NMSE must be within 1 % of the float model's, the trial must say the board ran the
model's weights hash, and the script's own numbers must be these.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

REPO = Path(__file__).resolve().parents[2]
MARGIN_S = 10.0
TICK_US = 10_000


def nmse(theta: np.ndarray, theta_hat: np.ndarray) -> float:
    return float(np.sum((theta - theta_hat) ** 2) / np.sum((theta - theta.mean()) ** 2))


@pytest.mark.usefixtures("native")
def test_record_train_flash_record_again(tmp_path: Path) -> None:
    started = time.monotonic()
    done = subprocess.run(
        [
            sys.executable,
            str(REPO / "tools" / "full_loop.py"),
            "--train-seconds",
            "60",
            "--test-seconds",
            "40",
            "--seed",
            "9",
            "--work",
            str(tmp_path),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=REPO,
    )
    assert done.returncode in (0, 1), done.stderr
    reported = json.loads(done.stdout)

    model = json.loads((tmp_path / "model" / "model.json").read_text())
    lags, sensors = model["lags"], model["sensors"]
    mean, scale = np.array(model["scaler"]["mean"]), np.array(model["scaler"]["scale"])
    coef, intercept = np.array(model["ridge"]["coef"]), model["ridge"]["intercept"]
    header = (tmp_path / "model" / "readout_weights.h").read_text()
    model_hash = re.search(r"kReadoutWeightsHash = (0x[0-9A-F]{8})u;", header)[1]
    default_hash = re.search(
        r"kReadoutWeightsHash = (0x[0-9A-F]{8})u;", (REPO / "firmware" / "include" / "readout_weights.h").read_text()
    )[1]
    first = json.loads((tmp_path / "train.json").read_text())
    second = json.loads((tmp_path / "test.json").read_text())
    assert first["firmware"]["weights_hash"] == default_hash, "the rig started with the checked-in weights"
    assert second["firmware"]["weights_hash"] == model_hash != default_hash, "then ran the flashed ones"
    assert first["complete"] and second["complete"]

    ticks = pd.read_csv(tmp_path / "test.csv")
    t_rel = ticks["t_s"] - ticks["t_s"].iloc[0]
    kept = ticks[(t_rel >= MARGIN_S) & (t_rel <= t_rel.iloc[-1] - MARGIN_S)].reset_index(drop=True)
    counts = kept[[f"count_{s + 1}" for s in sensors]].to_numpy(float).clip(0, 32767)
    t_us = kept["device_time_us"].to_numpy()
    rows = np.arange(lags - 1, len(kept))
    whole = np.array([np.all(np.diff(t_us[j - lags + 1 : j + 1]) == TICK_US) for j in rows])
    valid = (kept["mocap_valid"].to_numpy()[rows] == 1) & kept["theta_deg"].notna().to_numpy()[rows]
    rows = rows[whole & valid]
    x = np.stack([counts[rows - k] for k in range(lags)], axis=1).reshape(len(rows), -1)  # lag-major
    float_hat = intercept + ((x - mean) / scale) @ coef
    chip_hat = kept["theta_hat_deg"].to_numpy()[rows]
    theta = kept["theta_deg"].to_numpy()[rows]
    nmse_float, nmse_chip = nmse(theta, float_hat), nmse(theta, chip_hat)
    print(
        f"\nfull loop in {time.monotonic() - started:.0f} s: second trial, {len(rows)} samples: NMSE against mocap "
        f"{nmse_float:.5f} float model (host), {nmse_chip:.5f} on-chip ({100 * (nmse_chip / nmse_float - 1):+.4f} "
        f"%); max |on-chip - float| {np.max(np.abs(chip_hat - float_hat)):.4f} deg; fixed point (script) "
        f"{reported['nmse_fixed']:.5f}"
    )

    assert len(rows) > 0.9 * (len(kept) - lags + 1), "nearly every tick after the margins is a sample"
    assert len(np.unique(chip_hat)) > 500, "the chip's estimate moves: it is not the placeholder's 0"
    assert abs(nmse_chip - nmse_float) <= 0.01 * nmse_float
    assert nmse_float < 1.0, "the model is better than predicting the mean"
    assert reported["ok"] and done.returncode == 0
    assert reported["samples"] == len(rows)
    assert reported["nmse_float"] == pytest.approx(nmse_float, rel=1e-9)
    assert reported["nmse_on_chip"] == pytest.approx(nmse_chip, rel=1e-9)
