"""``host study`` as a library: trials in, the paper's per-trial metrics and its aggregate comparisons out.

Per trial (:func:`analyse_trial`), always through the training pipeline's own rules
(:func:`pneumarc.train.dataset.trial_samples`: the first and last 10 s dropped, rows without
valid mocap are no sample but still lags, a window across a lost frame is no sample, the
chronological 70/30 split):

- **NMSE** (Eq. 8): the paper's readout (5 pouches x 20 lags, StandardScaler + Ridge α = 0.01,
  :func:`pneumarc.train.ridge.fit`) fitted on the trial's first 70 % and scored on the rest;
  one readout per trial, as the paper's per-trial NMSE.
- **MC** (Eq. 9): :mod:`pneumarc.study.metrics`; the inputs u are the commanded pressures of
  segments 2-4 (``p_cmd_N_psi``), segment 3 alone for the axial waveform (the paper), and
  otherwise those of the three that change. The samples are the pipeline's with a window of
  K + 1 = 41 rows and every row a target (MC needs no mocap).
- **Diversity** (Eqs. 10-12, sensitivity, Fig. 4a's pouch spread, θ's spread): on every row
  between the margins, pressures in psi.
- **Ablation** (Sec. 4.3): NMSE and MC of all 31 pouch subsets, from one Gram matrix per trial
  (:mod:`pneumarc.study.ablation`).

A trial without ground truth (no valid θ between the margins) has no NMSE and no ablation
NMSE, and keeps its MC and diversity. :func:`run_study` reads the trials, refuses what cannot be
compared (one :class:`PneumaError` line each: an incomplete trial, mixed sampling rates or
sensor maps, a trial too short for the margins and lags), and aggregates (:mod:`pneumarc.study.report`
renders the result beside the paper's numbers).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.study import metrics as M
from pneumarc.study import stats as S
from pneumarc.study.ablation import ALL_POUCHES, GramStats, Problem, SubsetScore, best_subsets, subset_scores
from pneumarc.train.dataset import MARGIN_S, TrialSamples, choose_input, sanity_findings, trial_name, trial_samples
from pneumarc.train.ridge import fit, nmse
from pneumarc.trial import FORMAT_NAME, Trial, integrity_problem, read_trial

LAGS = 20  # n_tau: 0.2 s at 100 Hz
SEGMENTS = (2, 3, 4)  # the driven segments, whose commands are the inputs u
TOPOLOGY_ORDER = ("coupled", "sealed")
UNDECLARED = "undeclared"
RATE_TOLERANCE = 0.02  # two trials whose sampling rates differ by more than 2 % are not compared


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
    """The segments whose commands are MC's inputs (module docstring), or () and why not."""
    cols = {s: trial.ticks.get(f"p_cmd_{s}_psi") for s in SEGMENTS}
    waveform = (trial.meta.get("trial") or {}).get("waveform")
    wanted = (3,) if waveform == "axial" else SEGMENTS
    missing = [s for s in wanted if cols[s] is None or not np.all(np.isfinite(cols[s][rows]))]
    if missing:
        return (), f"no commanded pressure of segment {missing[0]} on every row between the margins"
    moving = tuple(s for s in wanted if np.ptp(cols[s][rows]) > 0)
    if not moving:
        return (), "the commanded pressures do not change"
    return moving, None


def trial_problems(trial: Trial, source: str = "auto", margin_s: float = MARGIN_S, lags: int = LAGS,
                   delays: int = M.DELAYS) -> TrialProblems:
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
        return {"name": self.name, **{k: self.settings.get(k) for k in ("topology", "p0_psi", "waveform", "pmax_psi",
                                                                        "period_s", "duration_s")},
                "source": self.source, "input": self.input, "rows": self.rows,
                "nmse": self.nmse, "mc": self.mc, "r_bar": self.r_bar, "ccc": self.ccc, "pc1_percent": 100 * self.pc1,
                "participation_ratio": self.pr, "pouch_std_psi": self.pouch_std_psi,
                "sensitivity_psi_per_deg": self.sensitivity, "bending_sd_deg": self.bending_sd_deg,
                "mc_inputs": [f"segment {s}" for s in self.inputs], "samples_train": self.samples_train,
                "samples_test": self.samples_test, "notes": self.notes,
                "subsets": [{"pouches": [f"P{i + 1}" for i in s.sensors], "nmse": s.nmse, "mc": s.mc}
                            for s in self.subsets]}


def _cross_correlation(x: np.ndarray, theta: np.ndarray, max_lag: int) -> np.ndarray:
    """(pouches, 2 max_lag + 1): Pearson correlation of each pouch at t + lag with θ at t."""
    xc = (x - x.mean(axis=0)) / x.std(axis=0)
    tc = (theta - theta.mean()) / theta.std()
    n = len(theta)
    out = np.empty((x.shape[1], 2 * max_lag + 1))
    for j, lag in enumerate(range(-max_lag, max_lag + 1)):
        a = xc[max(0, lag): n + min(0, lag)]
        b = tc[max(0, -lag): n - max(0, lag)]
        out[:, j] = a.T @ b / len(b)
    return out


def analyse_trial(trial: Trial, alpha: float = M.ALPHA, margin_s: float = MARGIN_S) -> TrialResult:
    """Every metric of one trial (module docstring). Raises PneumaError for a trial that cannot be used."""
    name = trial_name(trial)
    settings = dict(trial.meta.get("trial") or {})
    source_kind = str((trial.meta.get("source") or {}).get("kind", "unknown"))
    problems = trial_problems(trial, margin_s=margin_s)
    notes = [n for n in (problems.theta_reason, problems.memory_reason and f"no MC: {problems.memory_reason}") if n]

    # diversity over every row between the margins, in psi
    tk = trial_samples(_with_row_targets(trial), ALL_POUCHES, 1, "psi", margin_s)
    rows = tk.theta.astype(np.intp)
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
        model = fit(p.x[:p.n_train].copy(), p.y[:p.n_train, 0], ALL_POUCHES, LAGS, alpha, input_kind, overwrite=True)
        hat = model.predict(p.x[p.n_train:])
        e = nmse(p.y[p.n_train:, 0], hat)
        extra["test_theta"] = p.y[p.n_train:, 0]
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
        name, settings, source_kind, input_kind, len(trial), e, mc,
        M.mean_pairwise_correlation(psi), M.mean_ccc(psi), M.pc1_variance_share(psi), M.participation_ratio(psi),
        M.mean_pouch_std(psi), sensitivity, bending, problems.inputs,
        ts.n_train if ts is not None else None, (len(ts.x) - ts.n_train) if ts is not None else None,
        scores, notes, extra)


# --- reading and checking the trials -----------------------------------------------------------
def find_trials(paths: Sequence[str | os.PathLike[str]]) -> list[Path]:
    """Trial names (NAME, without .csv) from files and folders (a folder: every trial sidecar in it)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = []
            for meta in sorted(p.glob("*.json")):
                try:
                    doc = json.loads(meta.read_text(encoding="utf-8"))
                except (OSError, ValueError):  # not UTF-8 or not JSON: not a trial sidecar
                    continue
                if isinstance(doc, dict) and doc.get("format") == FORMAT_NAME:
                    found.append(meta.with_suffix(""))
            if not found:
                raise PneumaError(f"{p}: no trial files in this folder (NAME.json with NAME.csv beside it)")
            out += found
        else:
            name = p.with_suffix("") if p.suffix in (".csv", ".json") else p
            out.append(name)
    if not out:
        raise PneumaError("give the trials to study: files or campaign folders")
    seen = set()
    unique = []
    for name in out:
        key = os.path.normpath(name)
        if key not in seen:
            seen.add(key)
            unique.append(name)
    return unique


def sampling_rate_hz(trial: Trial) -> float:
    """The firmware's tick rate for a recorded trial; 1 / median Δt for an imported log."""
    if (trial.meta.get("source") or {}).get("kind") != "import":
        hz = (trial.meta.get("firmware") or {}).get("tick_hz")
        if hz:
            return float(hz)
    t = trial.ticks.get("t_s")
    if t is None or len(t) < 2:
        raise PneumaError(f"{trial_name(trial)}: no t_s column to tell its sampling rate")
    return 1.0 / float(np.median(np.diff(t)))


def sensor_map(trial: Trial) -> str:
    """What the five pouch columns were read from: the firmware's wiring for a recorded trial,
    "the sensing column's P1..P5 (lab log)" for an import (its mapping names P1..P5 itself)."""
    source = trial.meta.get("source") or {}
    if source.get("kind") == "import":
        return "a lab log's P1..P5 of the sensing column, as its import mapping names them"
    fw = trial.meta.get("firmware") or {}
    wiring = fw.get("pouch_wiring") or fw.get("pouch_map")
    if not wiring:
        return "unknown (no firmware pouch map in its metadata)"
    return "P1..P5 on " + ", ".join(map(str, wiring))


def check_comparable(trials: Sequence[Trial], margin_s: float = MARGIN_S, allow_incomplete: bool = False) -> None:
    """PneumaError (one line) unless every trial is complete (or ``allow_incomplete``), long enough,
    and sampled alike."""
    for t in trials:
        problem = integrity_problem(t)
        if problem and not allow_incomplete:
            raise PneumaError(f"{problem}: re-record it (host campaign re-records it when run again), leave it out, "
                              "or study it anyway with --allow-incomplete")
    for t in trials:
        ts = t.ticks.get("t_s")
        length = float(ts[-1] - ts[0]) if ts is not None and len(ts) else 0.0
        need_s = 2 * margin_s + (max(LAGS, M.DELAYS + 1) + 3) / (sampling_rate_hz(t) if length > 0 else 100.0)
        if length < need_s:
            raise PneumaError(f"{trial_name(t)} lasts {length:.1f} s: too short for the study, which drops "
                              f"{margin_s:g} s at each end and then needs {LAGS} lags and {M.DELAYS} delays "
                              f"(at least {need_s:.1f} s)")
    rates = [(sampling_rate_hz(t), t) for t in trials]
    r0, t0 = rates[0]
    for r, t in rates[1:]:
        if abs(r - r0) > RATE_TOLERANCE * r0:
            raise PneumaError(f"mixed sampling rates: {trial_name(t0)} at {r0:.1f} Hz, {trial_name(t)} at {r:.1f} Hz: "
                              f"the {LAGS} lags would span different times; study them apart")
    maps = [(sensor_map(t), t) for t in trials]
    m0, t0 = maps[0]
    for m, t in maps[1:]:
        if m != m0:
            raise PneumaError(f"mixed sensor maps: {trial_name(t0)} has {m0}; {trial_name(t)} has {m}: "
                              "the pouches would not be the same sensors; study them apart")


# --- the study ------------------------------------------------------------------------------
@dataclass
class StudyResult:
    """The per-trial results and every aggregate :mod:`pneumarc.study.report` shows."""

    trials: list[TrialResult]
    groups: list[str]
    aggregates: dict[str, Any]
    notes: list[str]


def _by(results: Sequence[TrialResult], **match: Any) -> list[TrialResult]:
    out = []
    for r in results:
        if all((r.topology if k == "topology" else r.settings.get(k)) == v for k, v in match.items()):
            out.append(r)
    return out


def _values(results: Sequence[TrialResult], attr: str) -> list[float]:
    return [getattr(r, attr) for r in results if getattr(r, attr) is not None]


def _summ(values: Sequence[float]) -> dict | None:
    s = S.summary(values)
    return s.to_dict() if s else None


def _test(fn: Callable[..., S.TestResult], *args: Any) -> dict:
    try:
        return fn(*args).to_dict()
    except PneumaError as e:
        return {"unavailable": str(e)}


def _pairs(results: Sequence[TrialResult], vary: str, a: Any, b: Any, key: Sequence[str], attr: str,
           **within: Any) -> tuple[list[float], list[float], list[str]]:
    """Values of ``attr`` on matched trials that differ only in ``vary`` (a vs b)."""
    left: dict[tuple, TrialResult] = {}
    right: dict[tuple, TrialResult] = {}
    for r in _by(results, **within):
        k = tuple(r.settings.get(x) for x in key)
        v = r.topology if vary == "topology" else r.settings.get(vary)
        if v == a:
            left.setdefault(k, r)
        elif v == b:
            right.setdefault(k, r)
    xs, ys, names = [], [], []
    for k in sorted(set(left) & set(right), key=str):
        x, y = getattr(left[k], attr), getattr(right[k], attr)
        if x is not None and y is not None:
            xs.append(x)
            ys.append(y)
            names.append(f"{left[k].name} vs {right[k].name}")
    return xs, ys, names


def _paired_test(xs: list[float], ys: list[float], what: str) -> dict:
    if not xs:
        return {"unavailable": f"no matched pairs ({what})"}
    return {**_test(S.wilcoxon, xs, ys), "pairs": len(xs)}


def _subset_values(results: Sequence[TrialResult], group: str, sensors: tuple[int, ...], attr: str) -> list[float]:
    out = []
    for r in _by(results, topology=group):
        sc = r.score(sensors)
        v = getattr(sc, attr) if sc is not None else None
        if v is not None:
            out.append(v)
    return out


def representative(results: Sequence[TrialResult], topology: str) -> TrialResult | None:
    """The paper's representative trial (Figs. 2a-b, 3): triangular, P0 = 1 psi, p_max 10 psi; else
    the first trial of that topology."""
    group = _by(results, topology=topology)
    for want in ({"waveform": "triangular", "p0_psi": 1.0, "pmax_psi": 10.0}, {"waveform": "triangular"}, {}):
        found = [r for r in group if all(r.settings.get(k) == v for k, v in want.items())]
        with_truth = [r for r in found if r.has_truth]
        if with_truth or found:
            return (with_truth or found)[0]
    return None


def aggregate(results: Sequence[TrialResult]) -> StudyResult:
    """Table 2, the Sec. 4 statistics, the regime and ablation tables (module docstring)."""
    groups = [g for g in (*TOPOLOGY_ORDER, UNDECLARED) if any(r.topology == g for r in results)]
    agg: dict[str, Any] = {"groups": {}}
    for g in groups:
        rs = _by(results, topology=g)
        agg["groups"][g] = {
            "trials": len(rs), "with_truth": sum(r.has_truth for r in rs),
            "nmse": _summ(_values(rs, "nmse")), "mc": _summ(_values(rs, "mc")),
            "r_bar": _summ(_values(rs, "r_bar")), "ccc": _summ(_values(rs, "ccc")),
            "sensitivity": _summ(_values(rs, "sensitivity")), "pc1": _summ(_values(rs, "pc1")),
            "pr": _summ(_values(rs, "pr")),
        }
    # Sec. 4.1: topology, waveforms, diversity vs NMSE
    xs, ys, names = _pairs(results, "topology", "coupled", "sealed", ("waveform", "p0_psi", "pmax_psi"), "nmse")
    topo: dict[str, Any] = {"wilcoxon_nmse": _paired_test(xs, ys, "coupled and sealed trials of the same waveform, "
                                                                  "P0 and p_max"), "pairs": names}
    gc, gs = agg["groups"].get("coupled"), agg["groups"].get("sealed")
    if gc and gs and gc["nmse"] and gs["nmse"] and gc["nmse"]["median"] > 0:
        topo["median_nmse_reduction"] = 1 - gs["nmse"]["median"] / gc["nmse"]["median"]
    if gc and gs and gc["mc"] and gs["mc"] and gc["mc"]["mean"] > 0:
        topo["mean_mc_ratio"] = gs["mc"]["mean"] / gc["mc"]["mean"]
    waveforms = sorted({r.settings.get("waveform") for r in results if r.settings.get("waveform")})
    topo["by_waveform"] = {g: {w: _summ(_values(_by(results, topology=g, waveform=w), "nmse")) for w in waveforms}
                           for g in groups}
    topo["kruskal_waveform"] = {}
    for g in groups:
        samples = [_values(_by(results, topology=g, waveform=w), "nmse") for w in waveforms]
        samples = [s for s in samples if s]
        topo["kruskal_waveform"][g] = (_test(S.kruskal, *samples) if len(samples) >= 2 else
                                       {"unavailable": f"{len(samples)} waveform(s) with an NMSE"})
    truth = [r for r in results if r.has_truth]
    topo["spearman_rbar_nmse"] = _test(S.spearman, [r.r_bar for r in truth], [r.nmse for r in truth])
    topo["spearman_pr_nmse"] = _test(S.spearman, [r.pr for r in truth], [r.nmse for r in truth])
    rep = {g: representative(results, g) for g in groups}
    topo["representative"] = {g: ({"name": r.name, "pc1_percent": 100 * r.pc1, "r_bar": r.r_bar}
                                  if r else None) for g, r in rep.items()}
    agg["topology"] = topo

    # Sec. 4.2: stiffness (P0) and actuation range (p_max)
    p0s = sorted({r.settings.get("p0_psi") for r in results if r.settings.get("p0_psi") is not None})
    regime: dict[str, Any] = {"p0": {}}
    for g in groups:
        regime["p0"][g] = {}
        for p in p0s:
            rs = _by(results, topology=g, p0_psi=p)
            if rs:
                regime["p0"][g][f"{p:g}"] = {"trials": len(rs), "r_bar": _summ(_values(rs, "r_bar")),
                                             "mc": _summ(_values(rs, "mc")), "nmse": _summ(_values(rs, "nmse")),
                                             "pouch_std_psi": _summ(_values(rs, "pouch_std_psi"))}
    pmaxes = sorted({r.settings.get("pmax_psi") for r in results if r.settings.get("pmax_psi") is not None})
    regime["pmax"] = {}
    if len(pmaxes) >= 2:
        lo, hi = pmaxes[0], pmaxes[-1]
        for g in groups:
            out = {"low": lo, "high": hi}
            for attr in ("bending_sd_deg", "nmse"):
                a, b, _ = _pairs(results, "pmax_psi", lo, hi, ("waveform", "p0_psi"), attr, topology=g)
                out[attr] = _paired_test(a, b, f"trials of the same waveform and P0 at p_max {lo:g} and {hi:g} psi")
            regime["pmax"][g] = out
    else:
        regime["pmax"]["unavailable"] = (f"p_max takes {len(pmaxes)} value(s) here; the test pairs trials at 5 and "
                                         "10 psi")
    agg["regime"] = regime

    # Sec. 4.3: the ablation
    select_group = "sealed" if any(r.topology == "sealed" and r.has_truth for r in results) else None
    pool = [r for r in truth if select_group is None or r.topology == select_group]
    ablation: dict[str, Any] = {"selected_on": select_group or "all"}
    if pool:
        best = best_subsets([r.subsets for r in pool])
        ablation["best"] = {str(m): [f"P{i + 1}" for i in s] for m, s in best.items()}
        ablation["by_m"] = {str(m): {g: {"nmse": _summ(_subset_values(results, g, s, "nmse")),
                                         "mc": _summ(_subset_values(results, g, s, "mc"))} for g in groups}
                            for m, s in best.items()}
        ref = select_group or groups[0]
        m1, m2, m5 = (ablation["by_m"].get(str(m), {}).get(ref, {}).get("nmse") for m in (1, 2, 5))
        if m1 and m2 and m5 and m1["median"] != m5["median"]:
            ablation["m2_share_of_improvement"] = (m1["median"] - m2["median"]) / (m1["median"] - m5["median"])
    else:
        ablation["unavailable"] = "no trial with ground truth"
    agg["ablation"] = ablation

    notes = []
    no_truth = [r.name for r in results if not r.has_truth]
    if no_truth:
        notes.append(f"no ground truth, so no NMSE (kept for MC and diversity): {', '.join(no_truth)}")
    return StudyResult(list(results), groups, agg, notes)


def run_study(paths: Sequence[str | os.PathLike[str]], alpha: float = M.ALPHA, margin_s: float = MARGIN_S,
              log: Callable[[str], None] | None = None, allow_incomplete: bool = False) -> StudyResult:
    """Reads the trials (files or folders), checks they can be compared, analyses and aggregates them.
    An incomplete trial is refused unless ``allow_incomplete`` (then the report says so)."""
    names = find_trials(paths)
    trials = []
    for n in names:
        t = read_trial(n)
        t.mocap = {}  # the raw mocap stream is not used here: half the memory of 36 trials of 200 s
        trials.append(t)
    check_comparable(trials, margin_s, allow_incomplete)
    notes = _data_notes(trials) + _missing_from_campaigns(paths, names)
    results = []
    total = len(trials)
    while trials:  # each trial is let go once analysed: its results hold what the report needs
        t = trials.pop(0)
        if log:
            log(f"[{len(results) + 1}/{total}] {trial_name(t)}")
        results.append(analyse_trial(t, alpha, margin_s))
    study = aggregate(results)
    study.notes = notes + study.notes
    return study


def _missing_from_campaigns(paths: Sequence[str | os.PathLike[str]], found: Sequence[Path]) -> list[str]:
    """For each campaign folder given, the planned trials that are not there (or not complete)."""
    notes = []
    have = {os.path.normpath(n) for n in found}
    for p in map(Path, paths):
        manifest = p / "campaign.json"
        if not (p.is_dir() and manifest.exists()):
            continue
        try:
            planned = [t["name"] for t in json.loads(manifest.read_text(encoding="utf-8")).get("plan", [])]
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            continue
        missing = [n for n in planned if os.path.normpath(p / n) not in have]
        if missing:
            notes.append(f"{p}: {len(missing)} of the campaign's {len(planned)} planned trials are not there: "
                         f"{', '.join(missing)}")
    return notes


def _data_notes(trials: Sequence[Trial]) -> list[str]:
    """What the trials' metadata says that bears on the comparison with the paper."""
    notes = []
    virtual = [t for t in trials if str((t.meta.get("source") or {}).get("port", "")).startswith("socket://")]
    if virtual:
        notes.append(f"{len(virtual)} trial(s) come from the virtual rig: the real firmware on a simulated board, the "
                     "lab's calibrated twin (soft-robotic-arm) as the arm; their numbers are the twin's, not the "
                     "lab arm's")
    short = sorted({float((t.meta.get("trial") or {}).get("duration_s") or 0) for t in trials} - {0.0})
    if short and short[0] < 200:
        kept = short[0] - 2 * MARGIN_S
        notes.append(f"trials of {', '.join(f'{d:g}' for d in short)} s, the paper's are 200 s: after the margins "
                     f"the shortest trains on {0.7 * kept:.0f} s and tests on {0.3 * kept:.0f} s (the paper: 126 and "
                     "54 s), a few of the 10 s periods")
    for t in trials:
        src = t.meta.get("source") or {}
        name = trial_name(t)
        problem = integrity_problem(t)
        if problem:
            notes.append(f"{problem} (studied anyway: --allow-incomplete)")
        notes += [f"{name}: {finding}" for finding in sanity_findings(t)]
        if src.get("kind") == "import":
            rate = src.get("pouch_update_rate_hz")
            if rate is not None and "sanity" not in t.meta:  # a newer import says it among its findings
                notes.append(f"{name}: a lab log; its pouch pressures take a new value on {rate:.1f} Hz of rows "
                             "(the logger repeats the last reading), so 20 lags hold a few distinct readings")
            sc = src.get("sensing_command") or {}
            if sc and sc.get("max_psi") is not None and sc.get("min_psi") is not None and sc["max_psi"] > sc["min_psi"]:
                notes.append(f"{name}: the sensing column's own regulator ({sc.get('column')}) moves "
                             f"{sc['min_psi']:.1f}-{sc['max_psi']:.1f} psi: the column is driven, neither the "
                             "paper's sealed nor its coupled column charged to P0 and closed")
        settings = t.meta.get("trial") or {}
        if not settings.get("topology"):
            notes.append(f"{name}: topology not declared: it is in the '{UNDECLARED}' column, not the paper's")
        w = settings.get("waveform")
        if w and w not in ("axial", "circular", "triangular"):
            notes.append(f"{name}: waveform {w!r} is not one of the paper's three")
    return notes
