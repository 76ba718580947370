"""``host train`` as a library: trials in, a float readout, its fixed-point twin and the scores out
(:func:`train`, :class:`TrainedReadout`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pneumarc.calibration import Calibration
from pneumarc.errors import PneumaError
from pneumarc.train.dataset import MARGIN_S, TrialSamples, choose_input, resolve_trials, trial_name, trial_samples
from pneumarc.train.fixed import MAX_LAGS, MAX_SENSORS, MAX_TERMS, FixedModel, emulate_windows
from pneumarc.train.input_range import InputRange, training_range, trial_provenance
from pneumarc.train.quantise import Quantised, psi_to_counts, quantise, restore
from pneumarc.train.ridge import FloatModel, fit, load_model, nmse, save_json
from pneumarc.trial import Trial

DEFAULT_SENSORS = (0, 1, 2, 3, 4)
DEFAULT_LAGS = 20  # n_tau: 0.2 s at 100 Hz
DEFAULT_ALPHA = 0.01
TARGET_REL_NMSE = 1e-3  # the fixed-point model may raise the test NMSE by at most 0.1 % ...
TARGET_MAX_DELTA_DEG = 0.05  # ... and differ from the float model by at most 0.05 deg on any test sample
CALIBRATIONS = ("nominal", "trial")


def parse_sensors(text: str) -> tuple[int, ...]:
    """``"2,3,5"`` (1-based pouch numbers P1..P5, as the paper writes them) -> (1, 2, 4), ascending."""
    items = [s.strip() for s in text.split(",")]
    try:
        pouches = [int(s) for s in items]
    except ValueError:
        raise PneumaError(f"--sensors {text!r}: expected pouch numbers 1..5 separated by commas, e.g. 2,3,5") from None
    return check_sensors([p - 1 for p in pouches], text)


def check_sensors(sensors: Sequence[int], shown: str | None = None) -> tuple[int, ...]:
    """0-based pouch indices, checked (0..4, no repeats) and sorted as the firmware needs them."""
    shown = shown if shown is not None else ",".join(str(s + 1) for s in sensors)
    if not sensors:
        raise PneumaError("--sensors: give at least one pouch (1..5)")
    bad = [s + 1 for s in sensors if not 0 <= s < MAX_SENSORS]
    if bad:
        raise PneumaError(f"--sensors {shown}: pouch {bad[0]} does not exist (the sensing column has P1..P5)")
    repeated = sorted({s + 1 for s in sensors if list(sensors).count(s) > 1})
    if repeated:
        raise PneumaError(f"--sensors {shown}: pouch {repeated[0]} is given more than once")
    return tuple(sorted(int(s) for s in sensors))


def check_lags(lags: int, m: int) -> int:
    """``lags`` when the firmware can hold it with ``m`` sensors (1..102 lags, m·L <= 511 terms)."""
    if not 1 <= lags <= MAX_LAGS:
        raise PneumaError(f"--lags {lags}: the firmware's readout holds 1..{MAX_LAGS} lags")
    if m * lags > MAX_TERMS:
        raise PneumaError(f"--lags {lags} with {m} sensors is {m * lags} terms: the firmware allows {MAX_TERMS}")
    return lags


def resolve_calibration(which: str | Calibration | None, trials: Sequence[Trial]) -> Calibration | None:
    """``nominal`` (shared/calibration.md at the firmware's ±6.144 V), ``trial`` (the trials'
    metadata, which must hold per-pouch offsets and gains, the same in every trial), or None."""
    if which is None or isinstance(which, Calibration):
        return which
    if which == "nominal":
        return Calibration.nominal(0)
    if which != "trial":
        raise PneumaError(f"--calibration {which!r}: expected one of {', '.join(CALIBRATIONS)}")
    found = []
    for t in trials:
        c = t.meta.get("calibration") or {}
        if not {"sensor_offset_counts", "sensor_gain_psi_per_count"} <= set(c):
            raise PneumaError(
                f"{trial_name(t)}: its metadata has no counts -> psi calibration "
                f"({c.get('source', 'none')}); give --calibration nominal if its psi came from the "
                "nominal conversion"
            )
        found.append(Calibration.from_dict(c))
    if any(
        (f.sensor_offset_counts, f.sensor_gain_psi_per_count)
        != (found[0].sensor_offset_counts, found[0].sensor_gain_psi_per_count)
        for f in found
    ):
        raise PneumaError("the trials' calibrations differ: one readout cannot fold them all")
    return found[0]


def _sha256(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def canonical_command(
    names: Sequence[str], sensors: Sequence[int], lags: int, alpha: float, source: str | None, calibration: str | None
) -> str:
    """The ``host train`` command line that trains this model (no output options)."""
    parts = [
        "host train",
        *names,
        "--sensors",
        ",".join(str(s + 1) for s in sensors),
        "--lags",
        str(lags),
        "--alpha",
        repr(float(alpha)),
    ]
    if source:
        parts += ["--input", source]
    if calibration:
        parts += ["--calibration", calibration]
    return " ".join(parts)


@dataclass
class TrainedReadout:
    """A trained readout: the float model, its integer twin (or why there is none) and the scores."""

    float_model: FloatModel
    quantised: Quantised | None
    fixed_unavailable: str | None
    command: str
    trials: list[dict[str, Any]]
    metrics: dict[str, Any]
    calibration: Calibration | None = None
    config: dict[str, Any] = field(default_factory=dict)
    input_range: InputRange | None = None  # the training inputs' range (shared/readout_format.md §8)

    @property
    def fixed(self) -> FixedModel | None:
        return self.quantised.model if self.quantised else None

    def summary(self) -> dict[str, Any]:
        """The machine-readable summary (``host train --json``)."""
        q = self.quantised
        return {
            "command": self.command,
            "trials": self.trials,
            **self.config,
            "pouches": [f"P{s + 1}" for s in self.float_model.sensors],
            **self.metrics,
            "quantisable": q is not None,
            "fixed_unavailable": self.fixed_unavailable,
            "fixed": q.summary() if q else None,
            "calibration": self.calibration.to_dict() if self.calibration else None,
            "input_range": self.input_range.to_dict() if self.input_range else None,
        }

    def to_dict(self) -> dict[str, Any]:
        """What ``model.json`` holds: the float model, then the summary (which includes the fixed model)."""
        return {**self.float_model.to_dict(), "training": self.summary()}


class _Stages:
    """Seconds per stage into ``timings`` (when it is not None)."""

    def __init__(self, timings: dict[str, float] | None) -> None:
        self.timings = timings
        self.t = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        if self.timings is not None:
            self.timings[stage] = self.timings.get(stage, 0.0) + now - self.t
        self.t = now


def _count_windows(
    windows: np.ndarray, sensors: Sequence[int], source: str, calibration: Calibration | None
) -> np.ndarray:
    """Windows (n, m, L) of a trial as the raw counts the firmware reads (psi through ``calibration``)."""
    if source == "psi":
        assert calibration is not None
        return psi_to_counts(windows, sensors, calibration)
    return windows.astype(np.int64)


def _fixed_predictions(
    model: Quantised, float_model: FloatModel, samples: TrialSamples, source: str, calibration: Calibration | None
) -> tuple[np.ndarray, np.ndarray, int]:
    """On a trial's test samples: θ̂ (deg) of the integer model, θ̂ of the float model on the same
    inputs (the counts the firmware reads; for a psi model, those counts back in psi through the
    calibration), and how many integer results saturated."""
    windows = samples.windows("test")
    counts = _count_windows(windows, model.model.sensors, source, calibration)
    out = emulate_windows(model.model, counts)
    if source == "psi":
        assert calibration is not None
        offset = np.asarray(calibration.sensor_offset_counts, dtype=float)[list(model.model.sensors)]
        gain = np.asarray(calibration.sensor_gain_psi_per_count, dtype=float)[list(model.model.sensors)]
        psi = (counts - offset[None, :, None]) * gain[None, :, None]
        same_inputs = float_model.predict(psi.transpose(0, 2, 1).reshape(len(psi), -1))
    else:
        same_inputs = float_model.predict(samples.features("test"))
    return out.theta_mdeg.astype(float) / 1000.0, same_inputs, int(out.saturated.sum())


def _nmse_or_none(theta: np.ndarray, theta_hat: np.ndarray) -> float | None:
    try:
        return nmse(theta, theta_hat)
    except PneumaError:
        return None


def train(
    trials: Sequence[Trial | str | os.PathLike[str]],
    sensors: Sequence[int] = DEFAULT_SENSORS,
    lags: int = DEFAULT_LAGS,
    alpha: float = DEFAULT_ALPHA,
    source: str = "auto",
    calibration: str | Calibration | None = None,
    margin_s: float = MARGIN_S,
    quantise_model: bool = True,
    timings: dict[str, float] | None = None,
    scheme: str = "error-feedback",
) -> TrainedReadout:
    """The paper's pipeline on ``trials`` (paths or :class:`pneumarc.trial.Trial`), sensors as
    0-based pouch indices; then, when possible, the fixed-point model and its scores.

    ``source`` is ``auto`` | ``counts`` | ``psi`` (what the features are, see
    :func:`pneumarc.train.dataset.choose_input`); ``calibration`` (``nominal``, ``trial`` or a
    :class:`Calibration`) lets a psi model be quantised. ``timings``, when given, receives the
    seconds each stage took (``read``, ``samples``, ``fit``, ``score``, ``quantise``). ``scheme``
    is how the integers are chosen (``error-feedback`` over the training samples, or ``nearest``:
    ``pneumarc.train.quantise``); the fixed-point model is scored against the float one on the
    same inputs, the counts the firmware reads. Raises PneumaError on bad input.

    :func:`train` runs the paper's fixed pipeline (``pneumarc.train.dataset`` for the samples,
    ``pneumarc.train.ridge`` for the fit) and, when the model reads ADC counts (or a calibration
    turns its psi into counts), quantises it for the firmware (``pneumarc.train.quantise``) and
    scores the integer model, through the bit-exact emulation (``pneumarc.train.fixed``), on the
    same test samples as the float one. :class:`TrainedReadout` is the result; it is saved as
    ``model.json`` and :func:`pneumarc.train.header.generate_header` turns it into
    ``readout_weights.h``.
    """
    clock = _Stages(timings)
    requested_source = source
    trial_list = resolve_trials(trials)
    clock.lap("read")
    sensors = check_sensors(sensors)
    lags = check_lags(int(lags), len(sensors))
    if not (isinstance(alpha, (int, float)) and math.isfinite(alpha) and alpha >= 0):
        raise PneumaError(f"--alpha {alpha}: expected a finite value >= 0")
    source = choose_input(trial_list, sensors, source)
    cal = resolve_calibration(calibration, trial_list)
    samples = [trial_samples(t, sensors, lags, source, margin_s) for t in trial_list]
    clock.lap("samples")

    n_train = sum(s.n_train for s in samples)
    x_train = np.empty((n_train, lags * len(sensors)))  # one allocation, filled trial by trial
    start = 0
    for s in samples:
        s.features("train", out=x_train[start : start + s.n_train])
        start += s.n_train
    y_train = np.concatenate([s.targets("train") for s in samples])
    model = fit(x_train, y_train, sensors, lags, float(alpha), source, overwrite=True)
    del x_train  # standardised and centred in place by the fit
    clock.lap("fit")
    nmse_train = nmse(y_train, np.concatenate([model.predict(s.features("train")) for s in samples]))
    test_hat = [model.predict(s.features("test")) for s in samples]
    y_test = np.concatenate([s.targets("test") for s in samples])
    float_hat = np.concatenate(test_hat)
    nmse_test = nmse(y_test, float_hat)
    clock.lap("score")

    quantised, unavailable = None, None
    if not quantise_model:
        unavailable = "not quantised (quantise_model=False)"
    elif source == "psi" and cal is None:
        unavailable = (
            "the model reads pressures (psi): the firmware reads ADC counts, so it is not quantised "
            "(give --calibration nominal, or trial, to fold a counts -> psi calibration into it)"
        )
    else:
        quantised = quantise(
            model,
            cal if source == "psi" else None,
            scheme=scheme,
            windows=None
            if scheme == "nearest"
            else (_count_windows(s.windows("train"), sensors, source, cal) for s in samples),
        )

    per_trial, fixed_hat, chip_hat, saturated = [], [], [], 0
    for s, hat in zip(samples, test_hat, strict=True):
        entry = {
            "name": s.name,
            **s.info,
            "samples_train": s.n_train,
            "samples_test": s.n_test,
            "nmse_test_float": _nmse_or_none(s.targets("test"), hat),
        }
        if quantised is not None:
            fh, ch, sat = _fixed_predictions(quantised, model, s, source, cal)
            fixed_hat.append(fh)
            chip_hat.append(ch)
            saturated += sat
            entry["nmse_test_fixed"] = _nmse_or_none(s.targets("test"), fh)
            entry["max_abs_delta_deg"] = float(np.max(np.abs(fh - ch)))
        per_trial.append(entry)

    metrics: dict[str, Any] = {
        "samples_train": int(len(y_train)),
        "samples_test": int(len(y_test)),
        "nmse_train": nmse_train,
        "nmse_test_float": nmse_test,
        "nmse_test_fixed": None,
        "nmse_rel_increase": None,
        "max_abs_delta_deg": None,
        "saturated_test_samples": None,
        "input_rounding_max_deg": None,
        "targets": {"rel_nmse_increase": TARGET_REL_NMSE, "max_abs_delta_deg": TARGET_MAX_DELTA_DEG, "met": None},
    }
    if quantised is not None:
        fixed_all, chip_all = np.concatenate(fixed_hat), np.concatenate(chip_hat)
        nmse_fixed, nmse_chip = nmse(y_test, fixed_all), nmse(y_test, chip_all)
        delta = float(np.max(np.abs(fixed_all - chip_all)))
        rel = (nmse_fixed - nmse_chip) / nmse_chip if nmse_chip > 0 else 0.0
        metrics.update(
            nmse_test_fixed=nmse_fixed, nmse_rel_increase=rel, max_abs_delta_deg=delta, saturated_test_samples=saturated
        )
        if source == "psi":  # the log's psi vs the whole counts the firmware would read: the log's rounding
            metrics["input_rounding_max_deg"] = float(np.max(np.abs(chip_all - float_hat)))
        metrics["targets"]["met"] = bool(rel <= TARGET_REL_NMSE and delta <= TARGET_MAX_DELTA_DEG)
    metrics["per_trial"] = per_trial
    clock.lap("quantise")

    names = [s.name for s in samples]
    cal_name = calibration if isinstance(calibration, str) else (cal.source if cal else None)
    command = canonical_command(
        names, sensors, lags, float(alpha), None if requested_source == "auto" else source, cal_name
    )
    trials_meta = [
        {"name": s.name, "rows": s.info["rows"], "sha256": _sha256(t.paths.csv), **trial_provenance(t.meta)}
        for s, t in zip(samples, trial_list, strict=True)
    ]
    in_range = training_range(samples, sensors, source, cal) if quantised is not None else None
    config = {
        "sensors": list(sensors),
        "lags": lags,
        "alpha": float(alpha),
        "input": source,
        "margin_s": margin_s,
        "split": "chronological per trial: the first floor(0.7 n) samples train, the rest test",
    }
    return TrainedReadout(model, quantised, unavailable, command, trials_meta, metrics, cal, config, in_range)


def save(readout: TrainedReadout, path: Path) -> None:
    """Writes ``model.json`` (atomically: a temporary file renamed over ``path``)."""
    save_json(path, readout.to_dict())


def load(path: str | os.PathLike[str]) -> TrainedReadout:
    """Reads a ``model.json`` back; the fixed-point model is derived again from the float one
    (and must be the one stored: a hand-edited file is refused)."""
    p = Path(path)
    if p.is_dir():
        p = p / "model.json"
    model = load_model(p)
    doc = json.loads(p.read_text(encoding="utf-8"))
    t = doc.get("training")
    if not isinstance(t, dict) or "command" not in t:
        raise PneumaError(f"{p}: no training record (was it written by `host train --out`?)")
    cal = Calibration.from_dict(t["calibration"]) if t.get("calibration") else None
    quantised = None
    if t.get("quantisable") and (t.get("fixed") or {}).get("scheme", "nearest") != "nearest":
        try:
            quantised = restore(model, cal if model.input == "psi" else None, t["fixed"])
        except PneumaError as e:
            raise PneumaError(f"{p}: {e}") from None
    elif t.get("quantisable"):
        quantised = quantise(model, cal if model.input == "psi" else None, scheme="nearest")
        stored = (t.get("fixed") or {}).get("model", {})
        if stored.get("hash") != f"0x{quantised.model.hash:08X}":
            raise PneumaError(
                f"{p}: its fixed-point model (hash {stored.get('hash')}) is not the one its float "
                f"model folds into (0x{quantised.model.hash:08X}): the file was edited"
            )
    metric_keys = (
        "samples_train",
        "samples_test",
        "nmse_train",
        "nmse_test_float",
        "nmse_test_fixed",
        "nmse_rel_increase",
        "max_abs_delta_deg",
        "saturated_test_samples",
        "input_rounding_max_deg",
        "targets",
        "per_trial",
    )
    config_keys = ("sensors", "lags", "alpha", "input", "margin_s", "split")
    in_range = InputRange.from_dict(t["input_range"]) if t.get("input_range") else None
    return TrainedReadout(
        model,
        quantised,
        t.get("fixed_unavailable"),
        t["command"],
        list(t.get("trials", [])),
        {k: t.get(k) for k in metric_keys},
        cal,
        {k: t.get(k) for k in config_keys},
        in_range,
    )


def with_calibration(
    readout: TrainedReadout, which: str | Calibration = "nominal", command: str | None = None
) -> TrainedReadout:
    """A psi model quantised after the fact through the ``nominal`` calibration (``host export
    --calibration nominal``) or through a given :class:`Calibration` (a board's record: ``host
    flash``), with the ``nearest`` scheme; its fixed-point scores are unknown (the trials are not
    at hand). ``command``, when given, is the command the header's banner names (default: the
    training command with ``--calibration nominal``)."""
    if readout.float_model.input != "psi":
        raise PneumaError("--calibration applies to a model over psi; this one reads ADC counts already")
    if isinstance(which, Calibration):
        cal = which
    elif which != "nominal":
        raise PneumaError(
            f"--calibration {which!r}: a saved model can only be folded through the nominal one "
            "(train again with --calibration trial to use the trials' own)"
        )
    else:
        cal = Calibration.nominal(0)
    q = quantise(readout.float_model, cal)
    targets = readout.metrics.get("targets")
    metrics = {
        **readout.metrics,
        "nmse_test_fixed": None,
        "nmse_rel_increase": None,
        "max_abs_delta_deg": None,
        "saturated_test_samples": None,
        "input_rounding_max_deg": None,
        "targets": {**targets, "met": None} if isinstance(targets, dict) else targets,  # not evaluated
    }
    if command is None:
        command = f"{readout.command} --calibration {which if isinstance(which, str) else cal.source}"
    return TrainedReadout(
        readout.float_model,
        q,
        None,
        command,
        readout.trials,
        metrics,
        cal,
        readout.config,
    )  # no range: the trials are not at hand


__all__ = [
    "CALIBRATIONS",
    "DEFAULT_ALPHA",
    "DEFAULT_LAGS",
    "DEFAULT_SENSORS",
    "TrainedReadout",
    "canonical_command",
    "check_lags",
    "check_sensors",
    "load",
    "parse_sensors",
    "resolve_calibration",
    "save",
    "train",
    "with_calibration",
    "load_model",
]
