"""Analysis of teleop-study exports: metrics, survey scoring, statistical tests, tables and figures.

The public surface (imported lazily, so ``import analysis`` stays cheap)::

    from analysis import run_analysis, AnalysisOptions      # the `teleop-study analyze` pipeline
    from analysis import sparc, log_dimensionless_jerk       # smoothness of a speed profile
    from analysis import trial_smoothness, trial_metrics_from_ticks  # per-trial tick metrics
    from analysis import score_surveys                       # survey items and composites
    from analysis import summarize, compare_conditions       # tidy summary and test frames

The analysis sits beside the core (simulation, control, maps) and imports none of the live, web,
API or pilot layers. The statistical tests are entries of ``stat_tests.py`` (a new test is one
entry there and its function); the survey instruments come with the export
(``instruments.json``), so a new instrument touches nothing here.
"""

from __future__ import annotations

import importlib

_EXPORTS: dict[str, str] = {
    "AnalysisError": "analysis.errors",
    "AnalysisOptions": "analysis.options",
    "make_options": "analysis.options",
    "AnalysisResult": "analysis.pipeline",
    "run_analysis": "analysis.pipeline",
    "log_dimensionless_jerk": "analysis.metrics",
    "sparc": "analysis.metrics",
    "tick_metrics_by_trial": "analysis.metrics",
    "trial_metrics_from_ticks": "analysis.metrics",
    "trial_smoothness": "analysis.metrics",
    "ScoredSurveys": "analysis.scoring",
    "nasa_tlx_pair_item": "analysis.scoring",
    "nasa_tlx_pair_items": "analysis.scoring",
    "score_surveys": "analysis.scoring",
    "StatSettings": "analysis.stat_settings",
    "compare_conditions": "analysis.stats",
    "compare_groups": "analysis.stats",
    "summarize": "analysis.stats",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'analysis' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
