"""The report's figures, after the paper's Figs. 2-5, with matplotlib (an optional dependency).

``pip install matplotlib`` (or ``pip install pneumarc[plot]``) to get them; without it the
report has every number and no pictures, and ``host study --figures`` says how to get them.
Drawn with the Agg backend (no display needed).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.study.aggregation import StudyResult, representative
from pneumarc.study.per_trial import TrialResult

COLORS = {"coupled": "#d95f02", "sealed": "#1b9e77", "undeclared": "#7570b3"}


def available() -> bool:
    return importlib.util.find_spec("matplotlib") is not None


def require() -> None:
    if not available():
        raise PneumaError(
            "the figures need matplotlib: pip install matplotlib (or pip install 'pneumarc[plot]'), "
            "or pass --no-figures"
        )


def _plt() -> ModuleType:
    """matplotlib.pyplot on the Agg backend."""
    # matplotlib is an optional dependency (pneumarc[plot]): imported here, when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _box(ax: Any, data: Sequence[Sequence[float]], labels: Sequence[str], colors: Sequence[str]) -> None:
    """Box plots of ``data`` on ``ax`` (a matplotlib Axes: Any, since matplotlib is optional)."""
    keep = [(d, lab, c) for d, lab, c in zip(data, labels, colors, strict=True) if len(d)]
    if not keep:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        return
    b = ax.boxplot([k[0] for k in keep], whis=1.5, patch_artist=True)
    ax.set_xticks(range(1, len(keep) + 1), [k[1] for k in keep], fontsize=7)
    for patch, (_, _, c) in zip(b["boxes"], keep, strict=True):
        patch.set_facecolor(c)
        patch.set_alpha(0.5)


def fig2(study: StudyResult, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(9, 6.5))
    for ax, g in zip(axes[0], ("sealed", "coupled"), strict=True):
        r = representative(study.trials, g) if g in study.groups else None
        if r is None or "test_theta" not in r.extra:
            ax.text(0.5, 0.5, f"no {g} trial with ground truth", ha="center", va="center", transform=ax.transAxes)
            continue
        t = np.arange(len(r.extra["test_theta"])) / 100.0
        ax.plot(t, r.extra["test_theta"], color="k", lw=1, label="θ (mocap)")
        ax.plot(t, r.extra["test_theta_hat"], color=COLORS[g], lw=1, label="θ̂ (readout)")
        ax.set_title(f"{g}: {r.name.split('/')[-1]}, NMSE {r.nmse:.3f}", fontsize=8)
        ax.set_xlabel("test time (s)")
        ax.set_ylabel("θ (deg)")
        ax.legend(fontsize=7)
    waveforms = sorted({r.settings.get("waveform") or "-" for r in study.trials})
    data, labels, colors = [], [], []
    for w in waveforms:
        for g in study.groups:
            data.append(
                [
                    r.nmse
                    for r in study.trials
                    if r.topology == g and (r.settings.get("waveform") or "-") == w and r.nmse is not None
                ]
            )
            labels.append(f"{w}\n{g}")
            colors.append(COLORS.get(g, "grey"))
    _box(axes[1][0], data, labels, colors)
    axes[1][0].set_ylabel("test NMSE")
    axes[1][0].set_title("(c) NMSE by waveform and topology", fontsize=8)
    _box(
        axes[1][1],
        [[r.mc for r in study.trials if r.topology == g and r.mc is not None] for g in study.groups],
        study.groups,
        [COLORS.get(g, "grey") for g in study.groups],
    )
    axes[1][1].set_ylabel("MC (K = 40)")
    axes[1][1].set_title("(d) delay-decoding memory proxy", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig3(study: StudyResult, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(9, 7))
    reps: list[tuple[str, TrialResult]] = [(g, r) for g in study.groups if (r := representative(study.trials, g))]
    for ax, g in zip(axes[0], ("coupled", "sealed"), strict=True):
        r = next((r for gg, r in reps if gg == g), None)
        if r is None:
            ax.text(0.5, 0.5, f"no {g} trial", ha="center", va="center", transform=ax.transAxes)
            continue
        im = ax.imshow(r.extra["corr"], vmin=-1, vmax=1, cmap="RdBu_r")
        ax.set_xticks(range(5), [f"P{i}" for i in range(1, 6)])
        ax.set_yticks(range(5), [f"P{i}" for i in range(1, 6)])
        ax.set_title(f"{g}: r̄ {r.r_bar:.3f} ({r.name.split('/')[-1]})", fontsize=8)
        fig.colorbar(im, ax=ax, fraction=0.046)
    for g, r in reps:
        axes[1][0].plot(
            range(1, 6),
            100 * r.extra["pca_cumulative"],
            "o-",
            color=COLORS.get(g, "grey"),
            label=f"{g} (PC1 {100 * r.pc1:.1f} %)",
        )
    axes[1][0].set_xlabel("principal components")
    axes[1][0].set_ylabel("cumulative variance (%)")
    axes[1][0].set_title("(c) cumulative PCA variance", fontsize=8)
    if reps:
        axes[1][0].legend(fontsize=7)
    for g, r in reps:
        if "xcorr" in r.extra:
            lags = np.arange(-100, 101) / 100.0
            for i, row in enumerate(r.extra["xcorr"]):
                axes[1][1].plot(
                    lags, row, color=COLORS.get(g, "grey"), alpha=0.4 + 0.12 * i, lw=1, label=g if i == 0 else None
                )
    axes[1][1].set_xlabel("lag of the pouch after θ (s)")
    axes[1][1].set_ylabel("correlation with θ")
    axes[1][1].set_title("(d) cross-correlation of each pouch with θ", fontsize=8)
    if axes[1][1].get_legend_handles_labels()[0]:
        axes[1][1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig4(study: StudyResult, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for g in study.groups:
        rs = [r for r in study.trials if r.topology == g and r.settings.get("p0_psi") is not None]
        if not rs:
            continue
        p0s = sorted({r.settings["p0_psi"] for r in rs})
        c = COLORS.get(g, "grey")
        std = [np.mean([r.pouch_std_psi for r in rs if r.settings["p0_psi"] == p]) for p in p0s]
        axes[0].plot(p0s, std, "o-", color=c, label=g)
        med = [
            np.median([r.nmse for r in rs if r.settings["p0_psi"] == p and r.nmse is not None] or [np.nan]) for p in p0s
        ]
        axes[1].plot(p0s, med, "o-", color=c, label=g)
        for r in rs:
            if r.nmse is not None:
                axes[1].plot(r.settings["p0_psi"], r.nmse, ".", color=c, alpha=0.5)
    axes[0].set_xlabel("P0 (psi)")
    axes[0].set_ylabel("mean pouch pressure SD (psi)")
    axes[0].set_title("(a) pouch pressure spread", fontsize=8)
    axes[1].set_xlabel("P0 (psi)")
    axes[1].set_ylabel("test NMSE (median, trials as dots)")
    axes[1].set_title("(b) estimation NMSE", fontsize=8)
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no trial declares its P0", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig5(study: StudyResult, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    best = study.aggregates["ablation"].get("best", {})
    for ax, attr, label in ((axes[0], "nmse", "test NMSE"), (axes[1], "mc", "MC (K = 40)")):
        data, labels, colors = [], [], []
        for m in sorted(best, key=int):
            sensors = tuple(int(p[1:]) - 1 for p in best[m])
            for g in study.groups:
                vals = [
                    getattr(sc, attr)
                    for r in study.trials
                    if r.topology == g and (sc := r.score(sensors)) and getattr(sc, attr) is not None
                ]
                data.append(vals)
                labels.append(",".join(best[m]).replace("P", "") + f"\n{g[0]}")
                colors.append(COLORS.get(g, "grey"))
        _box(ax, data, labels, colors)
        ax.set_ylabel(label)
    axes[0].set_title("(a) NMSE of the best subset at each m (c coupled, s sealed)", fontsize=8)
    axes[1].set_title("(b) MC of the same subsets", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_all(study: StudyResult, folder: Path) -> list[Path]:
    """The four figures into ``folder``; returns their paths."""
    require()
    out = []
    for name, draw in (
        ("fig2_performance.png", fig2),
        ("fig3_diversity.png", fig3),
        ("fig4_regime.png", fig4),
        ("fig5_ablation.png", fig5),
    ):
        draw(study, folder / name)
        out.append(folder / name)
    return out
