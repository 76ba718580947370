"""``host campaign`` and ``host study``: the paper's matched trials recorded, and its results recomputed.

Recording: :mod:`~pneumarc.study.campaign`. One trial: :mod:`~pneumarc.study.per_trial` (with
:mod:`~pneumarc.study.metrics`, :mod:`~pneumarc.study.ablation`). Many: :mod:`~pneumarc.study.inputs`,
:mod:`~pneumarc.study.aggregation`, :mod:`~pneumarc.study.stats`. Beside the paper: :mod:`~pneumarc.study.report`.
"""

from pneumarc.study.aggregation import StudyResult, run_study
from pneumarc.study.campaign import PRESETS, PlannedTrial, Rig, plan, run_campaign
from pneumarc.study.per_trial import TrialResult, analyse_trial
from pneumarc.study.report import markdown, table2, to_json, write_report

__all__ = [
    "PRESETS",
    "PlannedTrial",
    "Rig",
    "StudyResult",
    "TrialResult",
    "analyse_trial",
    "markdown",
    "plan",
    "run_campaign",
    "run_study",
    "table2",
    "to_json",
    "write_report",
]
