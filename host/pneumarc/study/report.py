"""The study's report: the paper's tables and statistics with ours beside them (:mod:`pneumarc.study.published`),
as Markdown (:func:`markdown`, :func:`table2`), JSON (:func:`to_json`) and files (:func:`write_report`).

"mean ± sd" uses the sample standard deviation; medians and quartiles interpolate linearly; a
statistic that cannot be computed on these trials says why instead of a number.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.study import figures as _figures
from pneumarc.study import published as PUB
from pneumarc.study.aggregation import StudyResult
from pneumarc.trial import write_json_atomic

FIGURES = ("fig2_performance.png", "fig3_diversity.png", "fig4_regime.png", "fig5_ablation.png")
PAPER_GROUPS = ("coupled", "sealed")


def _num(v: float | None, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if v != 0 and abs(v) < 10 ** -(digits - 1):
        return f"{v:.2g}"
    return f"{v:.{digits}f}"


def _p(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:.2g}" if v < 0.001 else f"{v:.3f}"


def _mean_sd(s: dict | None, digits: int) -> str:
    if not s:
        return "-"
    sd = "" if s["n"] < 2 else f" ± {_num(s['sd'], digits)}"
    return f"{_num(s['mean'], digits)}{sd}"


def _median(s: dict | None, digits: int = 3, iqr: bool = False) -> str:
    if not s:
        return "-"
    out = _num(s["median"], digits)
    return f"{out} [{_num(s['q1'], digits)}, {_num(s['q3'], digits)}]" if iqr and s["n"] > 1 else out


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    line = "| " + " | ".join(str(h).ljust(w) for h, w in zip(header, widths, strict=True)) + " |"
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    body = ["| " + " | ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) + " |" for r in rows]
    return "\n".join([line, sep, *body])


TABLE2_ROWS = (  # key, label, how ours is summarised, digits
    ("nmse", "Median estimation NMSE (↓)", "median", 3),
    ("mc", "Mean MC (K=40, ↑)", "mean", 1),
    ("r_bar", "Pearson corr. r̄ (↓)", "mean", 3),
    ("ccc", "CCC ρ̄c (↓)", "mean", 3),
    ("sensitivity", "Sensitivity (PSI/deg, ↑)", "mean", 4),
)


def table2(study: StudyResult) -> str:
    """Table 2 as a Markdown table: per group, ours (n trials) and, for coupled and sealed, the paper's."""
    header = ["Metric"]
    for g in study.groups:
        info = study.aggregates["groups"][g]
        n = (
            f"n={info['trials']}"
            if info["with_truth"] == info["trials"]
            else f"n={info['trials']}, {info['with_truth']} with θ"
        )
        header.append(f"{g} ({n})")
        if g in PAPER_GROUPS:
            header.append(f"{g}, paper (n=18)")
    rows = []
    for key, label, how, digits in TABLE2_ROWS:
        row = [label]
        for g in study.groups:
            s = study.aggregates["groups"][g][key]
            row.append(_median(s, digits) if how == "median" else _mean_sd(s, digits))
            if g in PAPER_GROUPS:
                p = PUB.TABLE2[key][g]
                row.append(_num(p.value, digits) if p.sd is None else f"{_num(p.value, digits)} ± {_num(p.sd, digits)}")
        rows.append(row)
    return _md_table(header, rows)


def _test_cell(t: dict | None, stat: str = "p") -> str:
    if not t:
        return "-"
    if "unavailable" in t:
        return f"n/a ({t['unavailable']})"
    if stat == "rho":
        return f"ρ = {t['statistic']:.3f}, p = {_p(t['p'])} (n = {t['n']})"
    extra = f", {t['pairs']} pairs" if "pairs" in t else f", n = {t['n']}"
    return f"p = {_p(t['p'])} ({t['method']}{extra})"


def _pouches(sensors: Sequence[int] | Sequence[str]) -> str:
    return "{" + ", ".join(s if isinstance(s, str) else f"P{s + 1}" for s in sensors) + "}"


def markdown(study: StudyResult, title: str = "Study", command: str | None = None, figures: Sequence[str] = ()) -> str:
    """The whole report: the trials and what to know about them, Table 2, the statistics of
    Sec. 4.1-4.3 (each with the paper's value where it gives one), the ablation's subsets, and
    every trial's metrics."""
    a = study.aggregates
    out = [f"# {title}", ""]
    if command:
        out += [f"`{command}`", ""]
    n = len(study.trials)
    kinds = sorted({t.source for t in study.trials})
    inputs = sorted({t.input for t in study.trials})
    out += [
        f"{n} trial(s) ({', '.join(kinds)}; the readout reads {', '.join(inputs)}). The paper: {PUB.PAPER}, "
        f"{int(PUB.TRIALS.value)} trials. Every number of the paper below is from "
        "`pneumarc/study/published.py`, which says where the paper prints it.",
        "",
    ]
    out += [
        "Pipeline, fixed as the paper's: the first and last 10 s of each trial dropped; per trial a chronological "
        "70/30 split, 5 pouches x 20 lags, StandardScaler + Ridge α = 0.01; NMSE (Eq. 8) on the test part. MC "
        "(Eq. 9, K = 40) reconstructs the commanded pressures from the current pouch values (R² on the test part). "
        "r̄, CCC (population moments), PC1, PR and sensitivity on every row between the margins, in psi.",
        "",
    ]
    if study.notes:
        out += ["## What to know about these trials", ""] + [f"- {x}" for x in study.notes] + [""]

    out += [
        "## Table 2: aggregate comparison",
        "",
        table2(study),
        "",
        "Ours: median, or mean ± sample SD, over the trials of the column. The paper: 18 trials per topology.",
        "",
    ]

    t = a["topology"]
    rows = []
    red = t.get("median_nmse_reduction")
    rows.append(
        [
            "Median NMSE reduction, sealed vs coupled",
            f"{100 * red:.0f} %" if red is not None else "-",
            f"{100 * PUB.TOPOLOGY['median_nmse_reduction'].value:.0f} %",
        ]
    )
    rows.append(
        [
            "Paired Wilcoxon, NMSE coupled vs sealed",
            _test_cell(t["wilcoxon_nmse"]),
            f"p = {_p(PUB.TOPOLOGY['wilcoxon_nmse_p'].value)} (18 pairs)",
        ]
    )
    ratio = t.get("mean_mc_ratio")
    rows.append(
        [
            "Mean MC, sealed / coupled",
            _num(ratio, 1) if ratio is not None else "-",
            _num(PUB.TOPOLOGY["mean_mc_ratio"].value, 1),
        ]
    )
    for g in study.groups:
        paper = PUB.TOPOLOGY["kruskal_waveform_p"].get(g)
        rows.append(
            [
                f"Kruskal-Wallis over waveforms, NMSE, {g}",
                _test_cell(t["kruskal_waveform"][g]),
                f"p = {_p(paper.value)}" if paper else "-",
            ]
        )
    for key, label, paper_rho, paper_p in (
        (
            "spearman_rbar_nmse",
            "Spearman r̄ vs NMSE",
            PUB.TOPOLOGY["spearman_rbar_nmse"],
            PUB.TOPOLOGY["spearman_rbar_nmse_p"],
        ),
        (
            "spearman_pr_nmse",
            "Spearman PR vs NMSE",
            PUB.TOPOLOGY["spearman_pr_nmse"],
            PUB.TOPOLOGY["spearman_pr_nmse_p"],
        ),
    ):
        rows.append([label, _test_cell(t[key], "rho"), f"ρ = {paper_rho.value}, p = {_p(paper_p.value)} (n = 36)"])
    for g, rep in t["representative"].items():
        if rep:
            pc1 = PUB.TOPOLOGY["pc1_percent_representative_coupled"].value if g == "coupled" else None
            rows.append(
                [
                    f"PC1, representative {g} trial ({rep['name']})",
                    f"{rep['pc1_percent']:.1f} %",
                    f"{pc1:.1f} %" if pc1 else "-",
                ]
            )
    out += ["## Sec. 4.1: topology", "", _md_table(["Statistic", "Ours", "Paper"], rows), ""]
    waveforms = sorted({w for g in t["by_waveform"].values() for w in g})
    if waveforms:
        header = ["Waveform"]
        for g in study.groups:
            header += [f"{g}: median NMSE"] + (["paper"] if g in PAPER_GROUPS else [])
        rows = []
        for w in waveforms:
            row = [w]
            for g in study.groups:
                row.append(_median(t["by_waveform"][g].get(w), 3, iqr=True))
                if g in PAPER_GROUPS:
                    p = PUB.TOPOLOGY["median_nmse_by_waveform"].get(w, {}).get(g)
                    row.append(_num(p.value) if p else "-")
            rows.append(row)
        out += ["Median NMSE [IQR] by waveform (Fig. 2c):", "", _md_table(header, rows), ""]

    r = a["regime"]
    rows = []
    for g, by_p0 in r["p0"].items():
        for p0, v in by_p0.items():
            printed: list[str] = []
            if g == "coupled":
                for key, label in (
                    ("coupled_r_bar_p0", "r̄"),
                    ("coupled_mean_mc_p0", "MC"),
                    ("coupled_median_nmse_p0", "NMSE"),
                ):
                    pv = PUB.REGIME[key].get(p0)
                    if pv:
                        printed.append(f"{label} {pv.value:g}")
            elif g == "sealed":
                pv = PUB.REGIME["sealed_median_nmse_p0"].get(p0)
                if pv:
                    printed.append(f"NMSE {pv.value:g}")
            rows.append(
                [
                    g,
                    p0,
                    str(v["trials"]),
                    _mean_sd(v["r_bar"], 3),
                    _mean_sd(v["mc"], 1),
                    _median(v["nmse"], 3),
                    _mean_sd(v["pouch_std_psi"], 3),
                    ", ".join(printed) or "-",
                ]
            )
    out += ["## Sec. 4.2: stiffness (P0) and actuation range (p_max)", ""]
    if rows:
        out += [
            _md_table(
                [
                    "Topology",
                    "P0 (psi)",
                    "Trials",
                    "Mean r̄",
                    "Mean MC",
                    "Median NMSE",
                    "Mean pouch SD (psi, Fig. 4a)",
                    "Paper",
                ],
                rows,
            ),
            "",
        ]
    else:
        out += ["No trial declares its P0.", ""]
    if "unavailable" in r["pmax"]:
        out += [f"p_max: n/a ({r['pmax']['unavailable']}).", ""]
    else:
        rows = []
        for g, v in r["pmax"].items():
            pb = PUB.REGIME["pmax_bending_p"].get(g)
            pn = PUB.REGIME["pmax_nmse_p"].get(g)
            rows.append(
                [
                    g,
                    f"{v['low']:g} vs {v['high']:g}",
                    _test_cell(v["bending_sd_deg"]),
                    f"p = {_p(pb.value)}" if pb else "-",
                    _test_cell(v["nmse"]),
                    f"p = {_p(pn.value)}" if pn else "-",
                ]
            )
        out += [
            "Paired Wilcoxon over p_max (bending variability: SD of θ):",
            "",
            _md_table(["Topology", "p_max (psi)", "Bending variability", "paper", "NMSE", "paper"], rows),
            "",
        ]

    ab = a["ablation"]
    out += ["## Sec. 4.3: instrumented-sensor count", ""]
    if "unavailable" in ab:
        out += [f"n/a ({ab['unavailable']}).", ""]
    else:
        header = ["m", "Best subset (ours)", "Paper's"]
        for g in study.groups:
            header += [f"{g}: median NMSE [IQR]", f"{g}: median MC"]
        header += ["Paper (sealed NMSE, MC)"]
        rows = []
        for m in sorted(ab["best"], key=int):
            paper_best = PUB.ABLATION["best"].get(int(m))
            row = [m, _pouches(ab["best"][m]), _pouches(paper_best) if paper_best else "-"]
            for g in study.groups:
                v = ab["by_m"][m][g]
                row += [_median(v["nmse"], 3, iqr=True), _median(v["mc"], 1)]
            pn = PUB.ABLATION["sealed_median_nmse"].get(int(m))
            pm = PUB.ABLATION["sealed_median_mc"].get(int(m))
            row.append(
                f"{_num(pn.value) if pn else '-'}, {_num(pm.value, 1) if pm else ('near 0' if m == '1' else '-')}"
            )
            rows.append(row)
        pool = "sealed trials" if ab["selected_on"] == "sealed" else "trials with ground truth (none is sealed)"
        out += [
            f"Best subset per m: lowest median NMSE over the {pool}, as the paper chooses over its sealed "
            "trials; every column is evaluated on those same subsets.",
            "",
            _md_table(header, rows),
            "",
        ]
        share = ab.get("m2_share_of_improvement")
        shown = f"{100 * share:.1f} %" if share is not None else "-"
        out += [
            f"Share of the m = 1 -> 5 improvement of the median NMSE reached at m = 2: {shown} "
            f"(paper {100 * PUB.ABLATION['m2_share_of_improvement'].value:.1f} %); the paper's coupled median NMSE "
            "is "
            f"{PUB.ABLATION['coupled_median_nmse_range'].text} and its median MC "
            f"{PUB.ABLATION['coupled_median_mc_range'].text} at every m.",
            "",
        ]

    header = [
        "Trial",
        "Topology",
        "P0",
        "Waveform",
        "p_max",
        "NMSE",
        "MC",
        "r̄",
        "CCC",
        "PC1 %",
        "PR",
        "Sens. (psi/deg)",
        "θ SD (deg)",
    ]
    rows = []
    for tr in study.trials:
        s = tr.settings
        rows.append(
            [
                tr.name,
                tr.topology,
                _g(s.get("p0_psi")),
                s.get("waveform") or "-",
                _g(s.get("pmax_psi")),
                _num(tr.nmse),
                _num(tr.mc, 1),
                _num(tr.r_bar),
                _num(tr.ccc),
                f"{100 * tr.pc1:.1f}",
                _num(tr.pr, 2),
                _num(tr.sensitivity, 4),
                _num(tr.bending_sd_deg, 2),
            ]
        )
    out += ["## Every trial", "", _md_table(header, rows), ""]
    for tr in study.trials:
        for note in tr.notes:
            out.append(f"- {tr.name}: {note}")
    if any(tr.notes for tr in study.trials):
        out.append("")
    if figures:
        out += ["## Figures", ""] + [f"- [{f}]({f})" for f in figures] + [""]
    return "\n".join(out)


def _g(v: Any) -> str:
    return "-" if v is None else f"{v:g}"


def to_json(study: StudyResult, command: str | None = None) -> dict[str, Any]:
    """The report's numbers, machine-readable (``study.json``), the paper's beside ours."""

    def published(obj: Any) -> Any:
        if isinstance(obj, PUB.Published):
            return {"value": obj.value, "sd": obj.sd, "where": obj.where, **({"text": obj.text} if obj.text else {})}
        if isinstance(obj, dict):
            return {str(k): published(v) for k, v in obj.items()}
        if isinstance(obj, tuple):
            return [f"P{i + 1}" for i in obj]
        return obj

    return {
        "format": "pneumarc-study",
        "format_version": 1,
        "command": command,
        "notes": study.notes,
        "groups": study.groups,
        "aggregates": _clean(study.aggregates),
        "trials": [_clean(t.to_dict()) for t in study.trials],
        "paper": {
            "table2": published(PUB.TABLE2),
            "topology": published(PUB.TOPOLOGY),
            "regime": published(PUB.REGIME),
            "ablation": published(PUB.ABLATION),
        },
    }


def _clean(obj: Any) -> Any:
    """NaN and inf -> None, numpy scalars -> Python, for strict JSON."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_report(
    study: StudyResult,
    out: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    figures: bool | None = None,
    title: str = "Study",
    command: str | None = None,
) -> list[Path]:
    """Writes ``report.md``, ``study.json``, ``trials.csv`` (a row per trial) and (``figures`` True,
    or None and matplotlib present) the four figures (``fig2_performance.png`` ...
    ``fig5_ablation.png``, after the paper's Figs. 2-5) into the folder ``out`` (made if missing);
    returns the files written. It refuses to replace an existing file unless ``overwrite``, and
    checks that before writing any."""
    folder = Path(out)
    if figures is None:
        figures = _figures.available()
    names = ["report.md", "study.json", "trials.csv", *(FIGURES if figures else ())]
    if folder.exists() and not folder.is_dir():
        raise PneumaError(f"{folder} is a file: --out names a folder for the report")
    if not overwrite:
        for n in names:
            if (folder / n).exists():
                raise PneumaError(f"{folder / n} exists: choose another --out, or pass --overwrite to replace it")
    if figures:
        _figures.require()
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    if figures:
        written += _figures.write_all(study, folder)
    text = markdown(study, title, command, [p.name for p in written])
    tmp = folder / "report.md.tmp"
    tmp.write_text(text + "\n", encoding="utf-8")
    os.replace(tmp, folder / "report.md")
    write_json_atomic(folder / "study.json", to_json(study, command))
    write_trials_csv(study, folder / "trials.csv")
    return [folder / "report.md", folder / "study.json", folder / "trials.csv", *written]


TRIAL_CSV_COLUMNS = (
    "trial",
    "topology",
    "p0_psi",
    "waveform",
    "pmax_psi",
    "duration_s",
    "nmse",
    "mc",
    "r_bar",
    "ccc",
    "pc1",
    "pr",
    "pouch_std_psi",
    "sensitivity_psi_per_deg",
    "bending_sd_deg",
)


def write_trials_csv(study: StudyResult, path: Path) -> None:
    """One row per trial with its settings and metrics (empty: not available), for a spreadsheet."""
    with open(path, "w", encoding="utf-8", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(TRIAL_CSV_COLUMNS)
        for t in study.trials:
            st = t.settings
            values = (
                t.name,
                t.topology,
                st.get("p0_psi"),
                st.get("waveform"),
                st.get("pmax_psi"),
                st.get("duration_s"),
                t.nmse,
                t.mc,
                t.r_bar,
                t.ccc,
                t.pc1,
                t.pr,
                t.pouch_std_psi,
                t.sensitivity,
                t.bending_sd_deg,
            )
            w.writerow(["" if v is None else f"{v:.10g}" if isinstance(v, float) else v for v in values])


def to_text(study: StudyResult) -> str:
    """What ``host study`` prints: Table 2 and the subsets found."""
    out = ["Table 2: aggregate comparison (ours beside the paper's)", "", table2(study), ""]
    ab = study.aggregates["ablation"]
    if "best" in ab:
        ours = ", ".join(_pouches(v) for _, v in sorted(ab["best"].items(), key=lambda kv: int(kv[0])))
        paper = ", ".join(_pouches(PUB.ABLATION["best"][m]) for m in sorted(PUB.ABLATION["best"]))
        pool = "the sealed trials" if ab["selected_on"] == "sealed" else "all trials (none is sealed)"
        out += [
            f"Best subsets by m (lowest median NMSE over {pool}): {ours}",
            f"  the paper's (over its sealed trials): {paper}",
            "",
        ]
    for note in study.notes:
        out.append(f"note: {note}")
    return "\n".join(out)
