"""The study over many trials: :func:`run_study` reads them, checks they compare, analyses each and
aggregates (Table 2, the statistics of Sec. 4.1-4.3, the ablation's subsets) into a :class:`StudyResult`,
which :mod:`pneumarc.study.report` renders beside the paper's numbers.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from pneumarc.errors import PneumaError
from pneumarc.study import metrics as M
from pneumarc.study import stats as S
from pneumarc.study.ablation import best_subsets
from pneumarc.study.inputs import check_comparable, data_notes, find_trials, missing_from_campaigns
from pneumarc.study.per_trial import UNDECLARED, TrialResult, analyse_trial
from pneumarc.train.dataset import MARGIN_S, trial_name
from pneumarc.trial import read_trial

TOPOLOGY_ORDER = ("coupled", "sealed")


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


def _levels(results: Sequence[TrialResult], key: str) -> list[Any]:
    """The values the trials declare for setting ``key`` (a waveform, P0, p_max), each once, sorted;
    a trial that leaves it unset (None, or an empty waveform) has none."""
    found: set[Any] = {r.settings[key] for r in results if r.settings.get(key) not in (None, "")}
    return sorted(found)


def _summ(values: Sequence[float]) -> dict | None:
    s = S.summary(values)
    return s.to_dict() if s else None


def _test(fn: Callable[..., S.TestResult], *args: Any) -> dict:
    try:
        return fn(*args).to_dict()
    except PneumaError as e:
        return {"unavailable": str(e)}


def _pairs(
    results: Sequence[TrialResult], vary: str, a: Any, b: Any, key: Sequence[str], attr: str, **within: Any
) -> tuple[list[float], list[float], list[str]]:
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
            "trials": len(rs),
            "with_truth": sum(r.has_truth for r in rs),
            "nmse": _summ(_values(rs, "nmse")),
            "mc": _summ(_values(rs, "mc")),
            "r_bar": _summ(_values(rs, "r_bar")),
            "ccc": _summ(_values(rs, "ccc")),
            "sensitivity": _summ(_values(rs, "sensitivity")),
            "pc1": _summ(_values(rs, "pc1")),
            "pr": _summ(_values(rs, "pr")),
        }
    # Sec. 4.1: topology, waveforms, diversity vs NMSE
    xs, ys, names = _pairs(results, "topology", "coupled", "sealed", ("waveform", "p0_psi", "pmax_psi"), "nmse")
    topo: dict[str, Any] = {
        "wilcoxon_nmse": _paired_test(xs, ys, "coupled and sealed trials of the same waveform, P0 and p_max"),
        "pairs": names,
    }
    gc, gs = agg["groups"].get("coupled"), agg["groups"].get("sealed")
    if gc and gs and gc["nmse"] and gs["nmse"] and gc["nmse"]["median"] > 0:
        topo["median_nmse_reduction"] = 1 - gs["nmse"]["median"] / gc["nmse"]["median"]
    if gc and gs and gc["mc"] and gs["mc"] and gc["mc"]["mean"] > 0:
        topo["mean_mc_ratio"] = gs["mc"]["mean"] / gc["mc"]["mean"]
    waveforms = _levels(results, "waveform")
    topo["by_waveform"] = {
        g: {w: _summ(_values(_by(results, topology=g, waveform=w), "nmse")) for w in waveforms} for g in groups
    }
    topo["kruskal_waveform"] = {}
    for g in groups:
        samples = [_values(_by(results, topology=g, waveform=w), "nmse") for w in waveforms]
        samples = [s for s in samples if s]
        topo["kruskal_waveform"][g] = (
            _test(S.kruskal, *samples)
            if len(samples) >= 2
            else {"unavailable": f"{len(samples)} waveform(s) with an NMSE"}
        )
    truth = [r for r in results if r.has_truth]
    topo["spearman_rbar_nmse"] = _test(S.spearman, [r.r_bar for r in truth], [r.nmse for r in truth])
    topo["spearman_pr_nmse"] = _test(S.spearman, [r.pr for r in truth], [r.nmse for r in truth])
    rep = {g: representative(results, g) for g in groups}
    topo["representative"] = {
        g: ({"name": r.name, "pc1_percent": 100 * r.pc1, "r_bar": r.r_bar} if r else None) for g, r in rep.items()
    }
    agg["topology"] = topo

    # Sec. 4.2: stiffness (P0) and actuation range (p_max)
    p0s = _levels(results, "p0_psi")
    regime: dict[str, Any] = {"p0": {}}
    for g in groups:
        regime["p0"][g] = {}
        for p in p0s:
            rs = _by(results, topology=g, p0_psi=p)
            if rs:
                regime["p0"][g][f"{p:g}"] = {
                    "trials": len(rs),
                    "r_bar": _summ(_values(rs, "r_bar")),
                    "mc": _summ(_values(rs, "mc")),
                    "nmse": _summ(_values(rs, "nmse")),
                    "pouch_std_psi": _summ(_values(rs, "pouch_std_psi")),
                }
    pmaxes = _levels(results, "pmax_psi")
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
        regime["pmax"]["unavailable"] = (
            f"p_max takes {len(pmaxes)} value(s) here; the test pairs trials at 5 and 10 psi"
        )
    agg["regime"] = regime

    # Sec. 4.3: the ablation
    select_group = "sealed" if any(r.topology == "sealed" and r.has_truth for r in results) else None
    pool = [r for r in truth if select_group is None or r.topology == select_group]
    ablation: dict[str, Any] = {"selected_on": select_group or "all"}
    if pool:
        best = best_subsets([r.subsets for r in pool])
        ablation["best"] = {str(m): [f"P{i + 1}" for i in s] for m, s in best.items()}
        ablation["by_m"] = {
            str(m): {
                g: {
                    "nmse": _summ(_subset_values(results, g, s, "nmse")),
                    "mc": _summ(_subset_values(results, g, s, "mc")),
                }
                for g in groups
            }
            for m, s in best.items()
        }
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


def run_study(
    paths: Sequence[str | os.PathLike[str]],
    alpha: float = M.ALPHA,
    margin_s: float = MARGIN_S,
    log: Callable[[str], None] | None = None,
    allow_incomplete: bool = False,
) -> StudyResult:
    """Reads the trials (files or folders), checks they can be compared, analyses and aggregates them.
    An incomplete trial is refused unless ``allow_incomplete`` (then the report says so)."""
    names = find_trials(paths)
    trials = []
    for n in names:
        t = read_trial(n)
        t.mocap = {}  # the raw mocap stream is not used here: half the memory of 36 trials of 200 s
        trials.append(t)
    check_comparable(trials, margin_s, allow_incomplete)
    notes = data_notes(trials) + missing_from_campaigns(paths, names)
    results: list[TrialResult] = []
    total = len(trials)
    while trials:  # each trial is let go once analysed: its results hold what the report needs
        t = trials.pop(0)
        if log:
            log(f"[{len(results) + 1}/{total}] {trial_name(t)}")
        results.append(analyse_trial(t, alpha, margin_s))
    study = aggregate(results)
    study.notes = notes + study.notes
    return study
