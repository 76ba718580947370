"""The paper's published numbers, each with where it is printed: the only place they are written.

The report (:mod:`pneumarc.study.report`) shows them beside ours and never computes with them,
except the derived ratios noted here (which the paper also prints).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypedDict


@dataclass(frozen=True)
class Published:
    value: float
    where: str
    sd: float | None = None  # "± sd" as printed
    text: str | None = None  # the printed form when it is not just the value (e.g. a range)


P = Published


class Topology(TypedDict):
    """Sec. 4.1's numbers: scalars, per topology, or per waveform and topology."""

    median_nmse_reduction: Published
    wilcoxon_nmse_p: Published
    mean_mc_ratio: Published
    kruskal_waveform_p: dict[str, Published]
    median_nmse_by_waveform: dict[str, dict[str, Published]]
    spearman_rbar_nmse: Published
    spearman_rbar_nmse_p: Published
    spearman_pr_nmse: Published
    spearman_pr_nmse_p: Published
    pc1_percent_representative_coupled: Published
    pc1_percent_coupled: Published


class Ablation(TypedDict):
    """Sec. 4.3's numbers: the best subsets (0-based pouches) per m, and the medians per m."""

    best: dict[int, tuple[int, ...]]
    best_where: str
    sealed_median_nmse: dict[int, Published]
    coupled_median_nmse_range: Published
    m2_share_of_improvement: Published
    sealed_median_mc: dict[int, Published]
    sealed_median_mc_m1: Published
    coupled_median_mc_range: Published


# Hebbal Manjunath, Wang, Li, Zhang, *Towards Effective Physical Reservoir Computing with a Pneumatic
# Soft Robot* (IFAC). The copy we have is the LaTeX source, without page numbers, so a number is
# located by its table, figure or section and paragraph ("Sec. 4.1 ¶1" is the first paragraph of
# Results, "Topology sets reservoir-state richness"). Values are as printed (rounded); "± x" is the
# paper's spread across trials (it does not say whether the standard deviation is the sample or the
# population one; ours is the sample one).
PAPER = "Hebbal Manjunath et al., Towards Effective Physical Reservoir Computing with a Pneumatic Soft Robot"
TRIALS = P(36, "Sec. 2.2 ¶3 (2 topologies x 3 waveforms x 3 P0 x 2 p_max)")
TRIALS_PER_TOPOLOGY = P(18, "Table 2 caption")

# Table 2: "Aggregate comparison across the 36 trials (18 per topology)".
TABLE2: dict[str, dict[str, Published]] = {
    "nmse": {
        "coupled": P(0.842, "Table 2, median estimation NMSE"),
        "sealed": P(0.148, "Table 2, median estimation NMSE"),
    },
    "mc": {"coupled": P(5.1, "Table 2, mean MC (K = 40)", 5.1), "sealed": P(22.9, "Table 2, mean MC (K = 40)", 6.5)},
    "r_bar": {
        "coupled": P(0.992, "Table 2, Pearson corr.", 0.005),
        "sealed": P(0.931, "Table 2, Pearson corr.", 0.055),
    },
    "ccc": {"coupled": P(0.902, "Table 2, CCC", 0.060), "sealed": P(0.112, "Table 2, CCC", 0.060)},
    "sensitivity": {
        "coupled": P(0.0072, "Table 2, sensitivity (PSI/deg)", 0.0012),
        "sealed": P(0.0044, "Table 2, sensitivity (PSI/deg)", 0.0015),
    },
}

# Sec. 4.1 (Results, "Topology sets reservoir-state richness") and Fig. 2.
TOPOLOGY: Topology = {
    "median_nmse_reduction": P(0.82, "Sec. 4.1 ¶1 (and the abstract): 82 % lower median NMSE, sealed vs coupled"),
    "wilcoxon_nmse_p": P(7.6e-6, "Sec. 4.1 ¶1: paired Wilcoxon signed-rank, two-sided, coupled vs sealed NMSE"),
    "mean_mc_ratio": P(4.5, "Sec. 1 ¶5: a 4.5x larger MC (22.9 / 5.1, Table 2)"),
    "kruskal_waveform_p": {
        "coupled": P(0.109, "Sec. 4.1 ¶1: Kruskal-Wallis over waveforms, coupled"),
        "sealed": P(0.085, "Sec. 4.1 ¶1: Kruskal-Wallis over waveforms, sealed"),
    },
    "median_nmse_by_waveform": {
        "axial": {"coupled": P(0.949, "Sec. 4.1 ¶1 (Fig. 2c)"), "sealed": P(0.238, "Sec. 4.1 ¶1 (Fig. 2c)")},
        "circular": {"coupled": P(0.956, "Sec. 4.1 ¶1 (Fig. 2c)"), "sealed": P(0.148, "Sec. 4.1 ¶1 (Fig. 2c)")},
        "triangular": {"coupled": P(0.732, "Sec. 4.1 ¶1 (Fig. 2c)"), "sealed": P(0.100, "Sec. 4.1 ¶1 (Fig. 2c)")},
    },
    "spearman_rbar_nmse": P(0.819, "Sec. 4.1 ¶2: Spearman r̄ vs NMSE over the 36 trials, p = 1.0e-9"),
    "spearman_rbar_nmse_p": P(1.0e-9, "Sec. 4.1 ¶2"),
    "spearman_pr_nmse": P(-0.772, "Sec. 4.1 ¶2: Spearman participation ratio vs NMSE, p = 3.5e-8"),
    "spearman_pr_nmse_p": P(3.5e-8, "Sec. 4.1 ¶2"),
    "pc1_percent_representative_coupled": P(
        99.0, "Sec. 4.1 ¶2, Fig. 3c: the representative coupled trial (triangular, P0 = 1 psi, 0-10 psi)"
    ),
    "pc1_percent_coupled": P(99.0, "Sec. 5 ¶1 (Discussion): PC1 ≈ 99 %", text="≈ 99"),
}

# Sec. 4.2 ("Robot stiffness and actuation range shape the operating regime") and Fig. 4.
REGIME: dict[str, dict[str, Published]] = {
    "coupled_r_bar_p0": {
        "1": P(0.986, "Sec. 4.2 ¶2: mean r̄, coupled, P0 = 1"),
        "3": P(0.995, "Sec. 4.2 ¶2: mean r̄, coupled, P0 = 3"),
    },
    "coupled_mean_mc_p0": {
        "1": P(10.6, "Sec. 4.2 ¶2: mean MC, coupled, P0 = 1"),
        "3": P(1.1, "Sec. 4.2 ¶2: mean MC, coupled, P0 = 3"),
    },
    "coupled_median_nmse_p0": {
        "1": P(0.560, "Sec. 4.2 ¶2: median NMSE, coupled, P0 = 1"),
        "3": P(1.002, "Sec. 4.2 ¶2: median NMSE, coupled, P0 = 3"),
    },
    "sealed_median_nmse_p0": {
        "1": P(0.081, "Sec. 4.2 ¶2: median NMSE, sealed, P0 = 1 (Fig. 4b)"),
        "2": P(0.226, "Sec. 4.2 ¶2: median NMSE, sealed, P0 = 2 (Fig. 4b)"),
        "3": P(0.133, "Sec. 4.2 ¶2: median NMSE, sealed, P0 = 3 (Fig. 4b)"),
    },
    "pmax_bending_p": {
        "coupled": P(0.004, "Sec. 4.2 ¶3: paired Wilcoxon, bending variability, p_max 5 vs 10"),
        "sealed": P(0.027, "Sec. 4.2 ¶3: paired Wilcoxon, bending variability, p_max 5 vs 10"),
    },
    "pmax_nmse_p": {
        "coupled": P(0.652, "Sec. 4.2 ¶3: paired Wilcoxon, NMSE, p_max 5 vs 10"),
        "sealed": P(0.426, "Sec. 4.2 ¶3: paired Wilcoxon, NMSE, p_max 5 vs 10"),
    },
}

# Sec. 4.3 ("Instrumented-sensor count limits observed diversity") and Fig. 5.
ABLATION: Ablation = {
    "best": {1: (4,), 2: (1, 4), 3: (1, 2, 4), 4: (0, 1, 2, 4), 5: (0, 1, 2, 3, 4)},  # 0-based: P5; P2,P5; ...
    "best_where": "Sec. 4.3 ¶2: {P5}, {P2, P5}, {P2, P3, P5}, {P1, P2, P3, P5}, {P1..P5} (lowest median NMSE over "
    "the 18 sealed trials)",
    "sealed_median_nmse": {
        1: P(0.985, "Sec. 4.3 ¶3 (Fig. 5a)"),
        2: P(0.169, "Sec. 4.3 ¶3 (Fig. 5a)"),
        3: P(0.139, "Sec. 4.3 ¶3 (Fig. 5a)"),
        4: P(0.138, "Sec. 4.3 ¶3 (Fig. 5a)"),
        5: P(0.148, "Sec. 4.3 ¶3 (Fig. 5a)"),
    },
    "coupled_median_nmse_range": P(0.842, "Sec. 4.3 ¶3: coupled flat at 0.842-0.881 over all m", text="0.842-0.881"),
    "m2_share_of_improvement": P(0.976, "Sec. 4.3 ¶3: m = 2 captures 97.6 % of the improvement toward m = 5"),
    "sealed_median_mc": {2: P(15.7, "Sec. 4.3 ¶3 (Fig. 5b)"), 5: P(22.8, "Sec. 4.3 ¶3 (Fig. 5b)")},
    "sealed_median_mc_m1": P(0.0, "Sec. 4.3 ¶3: sealed MC near zero at m = 1", text="near 0"),
    "coupled_median_mc_range": P(3.3, "Sec. 4.3 ¶3: coupled MC 3.3-5.0 median at all m", text="3.3-5.0"),
}
