"""``host campaign`` and ``host study``: the paper's matched trials recorded, and its results recomputed.

- :func:`plan` / :func:`run_campaign` (``pneumarc.study.campaign``): the paper's (or a demo's)
  matched trials, recorded on the virtual or a real rig into one folder, resumably, with a manifest;
- :func:`run_study` (``pneumarc.study.analysis``): trials -> per-trial metrics and the paper's
  aggregates (:class:`StudyResult`); :func:`analyse_trial` for one trial;
- metrics (``pneumarc.study.metrics``): NMSE, MC, r̄, CCC, PC1, PR, sensitivity on arrays;
- statistics (``pneumarc.study.stats``): Wilcoxon signed-rank, Kruskal-Wallis, Spearman, summaries;
- the ablation (``pneumarc.study.ablation``): every pouch subset from one Gram matrix per trial;
- :func:`write_report` / :func:`table2` (``pneumarc.study.report``): ours beside the paper's
  published numbers (``pneumarc.study.published``).
"""

from pneumarc.study.analysis import StudyResult, TrialResult, analyse_trial, run_study
from pneumarc.study.campaign import PRESETS, PlannedTrial, Rig, plan, run_campaign
from pneumarc.study.report import markdown, table2, to_json, write_report

__all__ = ["PRESETS", "PlannedTrial", "Rig", "StudyResult", "TrialResult", "analyse_trial", "markdown", "plan",
           "run_campaign", "run_study", "table2", "to_json", "write_report"]
