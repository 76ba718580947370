"""The paper's readout in floating point: standardised features, ridge with a bias, NMSE (Eq. 8);
:func:`fit` and :class:`FloatModel`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pneumarc.errors import PneumaError

MODEL_FORMAT = "pneumarc-readout-model"
MODEL_FORMAT_VERSION = 1


def nmse(theta: np.ndarray, theta_hat: np.ndarray) -> float:
    """The paper's Eq. 8: Σ (θ - θ̂)² / Σ (θ - θ̄)², θ̄ the mean of the θ given (the test set's)."""
    theta = np.asarray(theta, dtype=float)
    theta_hat = np.asarray(theta_hat, dtype=float)
    spread = float(np.sum((theta - theta.mean()) ** 2))
    if not spread > 0:
        raise PneumaError(f"θ is constant over these {len(theta)} samples: NMSE (Eq. 8) is undefined")
    return float(np.sum((theta - theta_hat) ** 2)) / spread


@dataclass(frozen=True, eq=False)  # arrays: no field-wise ==
class FloatModel:
    """A fitted readout: θ̂ = intercept + Σ_j coef[j] · (x[j] - mean[j]) / scale[j].

    Features are lag-major (Eq. 6): feature ``j = k * m + i`` is sensor ``sensors[i]`` (0-based
    pouch index) ``k`` ticks ago. ``input`` says what x is: ``counts`` (raw ADS1115 counts,
    clamped to 0..32767) or ``psi``. How it was trained is in
    :class:`pneumarc.train.pipeline.TrainedReadout`.
    """

    sensors: tuple[int, ...]
    lags: int
    alpha: float
    input: str
    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    intercept: float

    @property
    def m(self) -> int:
        return len(self.sensors)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """θ̂ in degrees for features (n, L*m), as StandardScaler.transform then Ridge.predict."""
        x = np.array(features, dtype=float)  # a copy: standardised in place below, as sklearn does
        if x.ndim != 2 or x.shape[1] != self.m * self.lags:
            raise PneumaError(
                f"expected {self.m * self.lags} features ({self.m} sensors x {self.lags} lags), "
                f"got {x.shape[1] if x.ndim == 2 else x.shape}"
            )
        x -= self.mean
        x /= self.scale
        return x @ self.coef + self.intercept

    def coef_by_sensor(self) -> np.ndarray:
        """coef, mean and scale rearranged as (3, m, L): [0] coef, [1] mean, [2] scale; [., i, k]
        belongs to sensor i at lag k (the firmware's W[i][k] layout)."""
        stack = np.stack([self.coef, self.mean, self.scale])
        return stack.reshape(3, self.lags, self.m).transpose(0, 2, 1)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": MODEL_FORMAT,
            "format_version": MODEL_FORMAT_VERSION,
            "sensors": list(self.sensors),
            "pouches": [f"P{s + 1}" for s in self.sensors],
            "lags": self.lags,
            "alpha": self.alpha,
            "input": self.input,
            "features": "lag-major: x = [S(t), S(t-1), ..., S(t-L+1)], feature k*m+i = sensors[i] k ticks ago",
            "scaler": {"mean": self.mean.tolist(), "scale": self.scale.tolist()},
            "ridge": {"coef": self.coef.tolist(), "intercept": self.intercept},
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "model") -> FloatModel:
        if d.get("format") != MODEL_FORMAT:
            raise PneumaError(f"{source}: not a PneumaRC readout model (format {d.get('format')!r})")
        if d.get("format_version") != MODEL_FORMAT_VERSION:
            raise PneumaError(
                f"{source}: model format version {d.get('format_version')}, this host reads "
                f"version {MODEL_FORMAT_VERSION}"
            )
        try:
            model = cls(
                tuple(int(s) for s in d["sensors"]),
                int(d["lags"]),
                float(d["alpha"]),
                str(d["input"]),
                np.array(d["scaler"]["mean"], dtype=float),
                np.array(d["scaler"]["scale"], dtype=float),
                np.array(d["ridge"]["coef"], dtype=float),
                float(d["ridge"]["intercept"]),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise PneumaError(f"{source}: malformed model ({type(e).__name__}: {e})") from None
        n = model.m * model.lags
        if any(len(a) != n for a in (model.mean, model.scale, model.coef)):
            raise PneumaError(
                f"{source}: expected {n} means, scales and coefficients ({model.m} sensors x {model.lags} lags)"
            )
        values = np.concatenate([model.mean, model.scale, model.coef, [model.intercept]])
        if not np.all(np.isfinite(values)) or np.any(model.scale <= 0):
            raise PneumaError(f"{source}: non-finite numbers or non-positive scales in the model")
        return model


def fit(
    features: np.ndarray,
    theta: np.ndarray,
    sensors: Sequence[int],
    lags: int,
    alpha: float,
    source: str,
    overwrite: bool = False,
) -> FloatModel:
    """StandardScaler + Ridge(alpha) on the training samples; returns the fitted model.

    ``overwrite=True`` lets both work in place on ``features`` (``copy=False``, ``copy_X=False``),
    which is then garbage: the same arithmetic on the same numbers, without two more copies of
    the largest array of the pipeline (363 MB for the paper's 36 trials).

    :func:`fit` is scikit-learn's ``StandardScaler`` (mean and population standard deviation of
    the training features) followed by ``Ridge(alpha, fit_intercept=True)``: the paper's "ridge
    regression with α = 0.01 after feature standardization". :class:`FloatModel` keeps what the
    two fitted objects hold (means, scales, coefficients, intercept) and predicts with the same
    operations in the same order, so a model saved to JSON and read back predicts bit for bit
    what the fitted scikit-learn objects predict.
    """
    if not (math.isfinite(alpha) and alpha >= 0):
        raise PneumaError(f"--alpha {alpha}: expected a finite value >= 0")
    if len(theta) < 2:
        raise PneumaError(f"{len(theta)} training samples: too few to fit")
    # scikit-learn is imported here, not with the module: it is 2 s of every `host` start.
    from sklearn.linear_model import Ridge
    from sklearn.preprocessing import StandardScaler

    scaler = StandardScaler(copy=not overwrite)
    z = scaler.fit_transform(features)
    ridge = Ridge(alpha=alpha, fit_intercept=True, copy_X=not overwrite)
    ridge.fit(z, theta)
    return FloatModel(
        tuple(int(s) for s in sensors),
        int(lags),
        float(alpha),
        source,
        np.asarray(scaler.mean_, dtype=float).copy(),
        np.asarray(scaler.scale_, dtype=float).copy(),
        np.asarray(ridge.coef_, dtype=float).copy(),
        float(ridge.intercept_),
    )


def save_json(path: Path, obj: dict[str, Any]) -> None:
    """Writes ``obj`` as JSON through a temporary file renamed over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=1, allow_nan=False)
        f.write("\n")
    os.replace(tmp, path)


def load_model(path: str | os.PathLike[str]) -> FloatModel:
    """Reads a model written by ``host train --out DIR`` (``DIR/model.json``, or DIR itself)."""
    p = Path(path)
    if p.is_dir():
        p = p / "model.json"
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PneumaError(f"{p} not found: a model is the model.json that `host train --out DIR` writes") from None
    except (OSError, json.JSONDecodeError) as e:
        raise PneumaError(f"{p}: cannot read the model ({e})") from None
    if not isinstance(d, dict):
        raise PneumaError(f"{p}: not a PneumaRC readout model")
    return FloatModel.from_dict(d, str(p))
