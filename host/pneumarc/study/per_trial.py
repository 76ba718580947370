"""One trial's metrics: its NMSE and MC problems as arrays, the readout fitted and scored, the diversity
metrics on the rows between its margins, and every pouch subset's scores (:func:`analyse_trial`).

The rules are the training pipeline's (:func:`pneumarc.train.dataset.trial_samples`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from pneumarc.study import metrics as M
from pneumarc.study.ablation import subset_scores
from pneumarc.study.regression import ALL_POUCHES, GramStats, Problem, SubsetScore
from pneumarc.train.dataset import MARGIN_S, TrialSamples, choose_input, trial_name, trial_samples
from pneumarc.train.ridge import fit, nmse
from pneumarc.trial import Trial

LAGS = 20  # n_tau: 0.2 s at 100 Hz
SEGMENTS = (2, 3, 4)  # the driven segments, whose commands are the inputs u
UNDECLARED = "undeclared"  # the group of a trial that does not declare its topology


@dataclass(frozen=True)
class TrialProblems:
    """One trial's two regression problems as arrays (None, with the reason, where impossible)."""

    name: str
    theta: Problem | None
    memory: Problem | None
    inputs: tuple[int, ...]
    theta_reason: str | None = None
    memory_reason: str | None = None
    theta_samples: TrialSamples | None = None


def _with_row_targets(trial: Trial, valid: np.ndarray | None = None) -> Trial:
    """The trial with θ replaced by each row's own number (NaN where ``valid`` is False): the
    pipeline's samples of it then carry, as targets, the trial rows they were taken at."""
    n = len(trial)
    rows = np.arange(n, dtype=float)
    if valid is not None:
        rows = np.where(valid, rows, np.nan)
    return replace(trial, ticks={**trial.ticks, "theta_deg": rows, "mocap_valid": np.ones(n)})


def valid_theta(trial: Trial) -> np.ndarray:
    """Rows with a ground-truth θ: finite ``theta_deg`` and ``mocap_valid`` 1 (where that column exists)."""
    theta = trial.ticks.get("theta_deg")
    if theta is None:
        return np.zeros(len(trial), dtype=bool)
    valid = np.isfinite(theta)
    mv = trial.ticks.get("mocap_valid")
    if mv is not None:
        valid &= mv == 1
    return valid


def input_segments(trial: Trial, rows: np.ndarray) -> tuple[tuple[int, ...], str | None]:
    """The segments whose commands are MC's inputs u, or () and why not: the commanded pressures
    of segments 2-4 (``p_cmd_N_psi``), segment 3 alone for the axial waveform (the paper), and
    otherwise those of the three that change on ``rows``."""
    waveform = (trial.meta.get("trial") or {}).get("waveform")
    wanted = (3,) if waveform == "axial" else SEGMENTS
    cols: dict[int, np.ndarray] = {}
    for s in wanted:
        col = trial.ticks.get(f"p_cmd_{s}_psi")
        if col is None or not np.all(np.isfinite(col[rows])):
            return (), f"no commanded pressure of segment {s} on every row between the margins"
        cols[s] = col[rows]
    moving = tuple(s for s in wanted if np.ptp(cols[s]) > 0)
    if not moving:
        return (), "the commanded pressures do not change"
    return moving, None


def rows_between_margins(trial: Trial, margin_s: float = MARGIN_S) -> np.ndarray:
    """The row numbers of ``trial`` between its margins, as the pipeline cuts them (the first and
    last ``margin_s`` seconds dropped): the rows the diversity metrics are computed on."""
    return trial_samples(_with_row_targets(trial), ALL_POUCHES, 1, "psi", margin_s).theta.astype(np.intp)


def trial_problems(
    trial: Trial, source: str = "auto", margin_s: float = MARGIN_S, lags: int = LAGS, delays: int = M.DELAYS
) -> TrialProblems:
    """The NMSE problem (lag-major features of all five pouches -> θ) and the MC problem (current
    pouch values -> every input k = 1..K ticks earlier) of one trial, split as the pipeline splits."""
    name = trial_name(trial)
    source = choose_input([trial], ALL_POUCHES, source)
    # MC: every row a target, windows of K + 1 rows; the targets are the row numbers.
    tm = trial_samples(_with_row_targets(trial), ALL_POUCHES, delays + 1, source, margin_s)
    rows = tm.theta.astype(np.intp)
    inputs, memory_reason = input_segments(trial, np.arange(rows[0] - delays, rows[-1] + 1))
    memory = None
    if inputs:
        u = np.column_stack([trial.ticks[f"p_cmd_{s}_psi"] for s in inputs])
        memory = Problem(tm.signals[tm.idx], M.lagged_targets(u, rows, delays), tm.n_train)
    theta = ts = None
    theta_reason = None
    between = trial_samples(_with_row_targets(trial), ALL_POUCHES, 1, source, margin_s).theta.astype(np.intp)
    if not valid_theta(trial)[between].any():
        theta_reason = "no ground truth: theta_deg is empty (or mocap_valid 0) on every row between the margins"
    else:
        ts = trial_samples(trial, ALL_POUCHES, lags, source, margin_s)
        theta = Problem(ts.features("all"), ts.theta[:, None], ts.n_train)
    return TrialProblems(name, theta, memory, inputs, theta_reason, memory_reason, ts)


@dataclass
class TrialResult:
    """One trial's settings and metrics (None where not available, with the reason in ``notes``)."""

    name: str
    settings: dict[str, Any]
    source: str  # "record", "import", ...
    input: str  # what the readout reads: counts or psi
    rows: int
    nmse: float | None
    mc: float | None
    r_bar: float
    ccc: float
    pc1: float  # fraction, 0..1
    pr: float
    pouch_std_psi: float
    sensitivity: float | None
    bending_sd_deg: float | None
    inputs: tuple[int, ...]
    samples_train: int | None
    samples_test: int | None
    subsets: list[SubsetScore]
    notes: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)  # for figures: traces, correlation matrix, ...

    @property
    def topology(self) -> str:
        return self.settings.get("topology") or UNDECLARED

    @property
    def has_truth(self) -> bool:
        return self.nmse is not None

    def score(self, sensors: tuple[int, ...]) -> SubsetScore | None:
        return next((s for s in self.subsets if s.sensors == sensors), None)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            **{
                k: self.settings.get(k)
                for k in ("topology", "p0_psi", "waveform", "pmax_psi", "period_s", "duration_s")
            },
            "source": self.source,
            "input": self.input,
            "rows": self.rows,
            "nmse": self.nmse,
            "mc": self.mc,
            "r_bar": self.r_bar,
            "ccc": self.ccc,
            "pc1_percent": 100 * self.pc1,
            "participation_ratio": self.pr,
            "pouch_std_psi": self.pouch_std_psi,
            "sensitivity_psi_per_deg": self.sensitivity,
            "bending_sd_deg": self.bending_sd_deg,
            "mc_inputs": [f"segment {s}" for s in self.inputs],
            "samples_train": self.samples_train,
            "samples_test": self.samples_test,
            "notes": self.notes,
            "subsets": [
                {"pouches": [f"P{i + 1}" for i in s.sensors], "nmse": s.nmse, "mc": s.mc} for s in self.subsets
            ],
        }


def _cross_correlation(x: np.ndarray, theta: np.ndarray, max_lag: int) -> np.ndarray:
    """(pouches, 2 max_lag + 1): Pearson correlation of each pouch at t + lag with θ at t."""
    xc = (x - x.mean(axis=0)) / x.std(axis=0)
    tc = (theta - theta.mean()) / theta.std()
    n = len(theta)
    out = np.empty((x.shape[1], 2 * max_lag + 1))
    for j, lag in enumerate(range(-max_lag, max_lag + 1)):
        a = xc[max(0, lag) : n + min(0, lag)]
        b = tc[max(0, -lag) : n - max(0, lag)]
        out[:, j] = a.T @ b / len(b)
    return out


def analyse_trial(trial: Trial, alpha: float = M.ALPHA, margin_s: float = MARGIN_S) -> TrialResult:
    """Every metric of one trial; raises PneumaError for a trial that cannot be used.

    - NMSE (Eq. 8): the paper's readout (5 pouches x 20 lags, StandardScaler + Ridge ``alpha``,
      :func:`pneumarc.train.ridge.fit`) fitted on the trial's first 70 % and scored on the rest;
    - MC (Eq. 9): the samples are the pipeline's with a window of K + 1 = 41 rows and every row
      a target (MC needs no mocap); the inputs are :func:`input_segments`;
    - diversity (Eqs. 10-12, sensitivity, Fig. 4a's pouch spread, θ's spread): on
      :func:`rows_between_margins`, pressures in psi;
    - the ablation (Sec. 4.3): NMSE and MC of all 31 pouch subsets (:mod:`pneumarc.study.ablation`).

    A trial without ground truth (no valid θ between the margins) has no NMSE and no ablation
    NMSE, and keeps its MC and diversity; ``notes`` says why."""
    name = trial_name(trial)
    settings = dict(trial.meta.get("trial") or {})
    source_kind = str((trial.meta.get("source") or {}).get("kind", "unknown"))
    problems = trial_problems(trial, margin_s=margin_s)
    notes = [n for n in (problems.theta_reason, problems.memory_reason and f"no MC: {problems.memory_reason}") if n]

    # diversity over every row between the margins, in psi
    rows = rows_between_margins(trial, margin_s)
    psi = trial.pressures_psi()[rows]
    valid = valid_theta(trial)[rows]
    theta_rows = trial.ticks["theta_deg"][rows][valid] if valid.any() else np.empty(0)
    extra: dict[str, Any] = {"corr": np.corrcoef(psi, rowvar=False)}
    lam = np.sort(np.clip(np.linalg.eigvalsh(np.cov(psi, rowvar=False)), 0, None))[::-1]
    extra["pca_cumulative"] = np.cumsum(lam) / lam.sum()
    sensitivity = bending = None
    if len(theta_rows) >= 3:
        sensitivity = M.mean_sensitivity(psi[valid], theta_rows)
        bending = M.bending_variability(theta_rows)
        extra["xcorr"] = _cross_correlation(psi[valid], theta_rows, 100)

    theta_stats = memory_stats = None
    e = None
    input_kind = choose_input([trial], ALL_POUCHES, "auto")
    if problems.theta is not None:
        p = problems.theta
        model = fit(p.x[: p.n_train].copy(), p.y[: p.n_train, 0], ALL_POUCHES, LAGS, alpha, input_kind, overwrite=True)
        hat = model.predict(p.x[p.n_train :])
        e = nmse(p.y[p.n_train :, 0], hat)
        extra["test_theta"] = p.y[p.n_train :, 0]
        extra["test_theta_hat"] = hat
        theta_stats = GramStats.of(p.x, p.y, p.n_train)
    mc = None
    if problems.memory is not None:
        p = problems.memory
        memory_stats = GramStats.of(p.x, p.y, p.n_train)
        mc = M.memory_from_r2(memory_stats.r2(list(ALL_POUCHES), alpha).reshape(M.DELAYS, -1))
    scores = subset_scores(theta_stats, memory_stats, LAGS, M.DELAYS, alpha)
    ts = problems.theta
    return TrialResult(
        name,
        settings,
        source_kind,
        input_kind,
        len(trial),
        e,
        mc,
        M.mean_pairwise_correlation(psi),
        M.mean_ccc(psi),
        M.pc1_variance_share(psi),
        M.participation_ratio(psi),
        M.mean_pouch_std(psi),
        sensitivity,
        bending,
        problems.inputs,
        ts.n_train if ts is not None else None,
        (len(ts.x) - ts.n_train) if ts is not None else None,
        scores,
        notes,
        extra,
    )
