"""The comparisons a protocol declares (:mod:`analysis.design`), run on an export's observations.

A comparison pools observations across tasks and cohorts: every observation of an included (task,
cohort) whose condition belongs to a group is relabelled to that group, and the groups are compared
per metric.

* ``unit: trial``: every non-practice trial is one observation (and every survey answer, one per
  participant, task and condition). Default tests: as the per-(task, cohort) tables
  (:func:`analysis.stats.compare_groups`: Mann-Whitney U, Brunner-Munzel, Mood's median, Welch's t
  where normality holds; Kruskal-Wallis and Dunn for three groups or more).
* ``unit: participant``: each participant's mean over the pooled observations of each group. When
  every participant has every group the design is within-subject and the default tests are paired
  (Wilcoxon signed-rank; Friedman then Conover), otherwise Mann-Whitney U or Kruskal-Wallis and
  Dunn (:mod:`analysis.participants`).

Outputs are tidy frames with a ``comparison`` column first: :data:`COMPARISON_TESTS_COLUMNS` and
the summary columns of :func:`analysis.stats.summarize` per group.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from analysis.design import AnalysisPlan, Comparison, metric_matches
from analysis.participants import family_tests, is_paired, participant_values
from analysis.stat_tests import StatTest, by_plan_name, stat_tests
from analysis.stats import TESTS_COLUMNS, StatResult, StatSettings, compare_groups, run_omnibus, summarize

#: The cohort label of pooled observations.
POOLED = "pooled"
COMPARISON_TESTS_COLUMNS: tuple[str, ...] = (
    "comparison", "metric", "unit", "design", "participants", "observations",
    *TESTS_COLUMNS[3:],
)
COMPARISON_SUMMARY_COLUMNS: tuple[str, ...] = (
    "comparison", "metric", "group", "mean", "median", "std", "min", "max", "q1", "q3", "count", "participants",
)


@dataclass
class ComparisonResult:
    """What :func:`run_comparisons` found.

    Attributes:
        tests: One row per test (:data:`COMPARISON_TESTS_COLUMNS`).
        summary: One row per comparison, metric and group (:data:`COMPARISON_SUMMARY_COLUMNS`).
        observations: The pooled observations, ``task`` = the comparison's name, ``cohort`` =
            :data:`POOLED`, ``condition`` = the group (for tables and figures).
        notes: What could not be compared and why.
    """

    tests: pd.DataFrame
    summary: pd.DataFrame
    observations: pd.DataFrame
    notes: list[str]


def pooled_observations(observations: pd.DataFrame, comparison: Comparison) -> pd.DataFrame:
    """The observations a comparison takes, relabelled: task -> comparison name, cohort ->
    :data:`POOLED`, condition -> group; metrics expanded from ``<instrument>.*``."""
    selected = np.zeros(len(observations), dtype=bool)
    for selection in comparison.include:
        hit = observations["task"].to_numpy() == selection.task
        if selection.cohorts is not None:
            hit &= observations["cohort"].isin(selection.cohorts).to_numpy()
        selected |= hit
    groups = comparison.condition_groups()
    taken = observations[selected & observations["condition"].isin(groups).to_numpy()]
    metrics = sorted({m for m in taken["metric"].unique() for pattern in comparison.metrics if metric_matches(pattern, m)})
    taken = taken[taken["metric"].isin(metrics)].copy()
    taken["source_task"], taken["source_cohort"], taken["source_condition"] = taken["task"], taken["cohort"], taken["condition"]
    taken["task"], taken["cohort"] = comparison.name, POOLED
    taken["condition"] = taken["condition"].map(groups)
    return taken


def default_tests(comparison: Comparison) -> str:
    """A description of the tests a comparison without ``tests`` runs."""
    if comparison.unit == "trial":
        return "Mann-Whitney U, Brunner-Munzel, Mood's median, Welch's t (normality permitting)" + (
            "; Kruskal-Wallis and Dunn" if len(comparison.groups) >= 3 else "")
    return "paired: Wilcoxon signed-rank (two groups) or Friedman and Conover; unpaired: Mann-Whitney U or Kruskal-Wallis and Dunn"


def _participant_tests(family: pd.DataFrame, groups: list[str], tests: list[str] | None, settings: StatSettings) -> tuple[str, int, list[StatResult]]:
    if tests is None:
        return family_tests(family, settings)
    table = family.pivot_table(index="participant", columns="condition", values="value", aggfunc="mean").reindex(columns=groups)
    paired = is_paired(table)
    design = "within" if paired else "between"
    n = int(table.notna().any(axis=1).sum())
    results: list[StatResult] = []
    unpaired = [t for t in tests if not by_plan_name(t).paired]
    if unpaired:
        results += compare_groups({g: table[g].dropna().to_numpy(dtype=float) for g in groups}, settings, unpaired)
    for test in stat_tests(paired=True):
        if test.plan_name and test.plan_name in tests:
            results += _paired(test, table, groups, settings) if paired else [
                _not_run(test, groups, "not every participant has every group, so there is nothing to pair")]
    return design, n, results


def _paired(test: StatTest, table: pd.DataFrame, groups: list[str], settings: StatSettings) -> list[StatResult]:
    """A paired test of the comparison's groups (participants as the rows of ``table``)."""
    aligned = {g: table[g].to_numpy() for g in groups}
    if test.kind == "omnibus":
        return run_omnibus(test, aligned, settings)
    if len(groups) != 2:
        return [StatResult(test.name, "all", "", method="not run", note=f"{test.label} compares two groups, this comparison has {len(groups)}")]
    return test.run(aligned, settings)


def _not_run(test: StatTest, groups: list[str], note: str) -> StatResult:
    group_a, group_b = (groups[0], groups[1]) if test.kind == "two_group" else ("all", "")
    return StatResult(test.name, group_a, group_b, method="not run", note=note)


def run_comparison(observations: pd.DataFrame, comparison: Comparison, settings: StatSettings = StatSettings(), *, ddof: int = 1) -> ComparisonResult:
    """Run one comparison on an export's observations (:func:`analysis.dataset.observations`)."""
    pooled = pooled_observations(observations, comparison)
    pooled = pooled[np.isfinite(pooled["value"].to_numpy(dtype=float))]
    groups = list(comparison.groups)
    notes: list[str] = []
    rows: list[dict] = []
    found = sorted(pooled["metric"].unique())
    for pattern in comparison.metrics:
        if not any(metric_matches(pattern, m) for m in found):
            notes.append(f"comparison {comparison.name!r}: the export has no {pattern!r} values in the included tasks")
    for metric in found:
        family = pooled[pooled["metric"] == metric]
        present = [g for g in groups if (family["condition"] == g).any()]
        if len(present) < len(groups):
            missing = sorted(set(groups) - set(present))
            notes.append(f"comparison {comparison.name!r}, {metric}: no values for group(s) {', '.join(missing)}; not tested")
            continue
        if comparison.unit == "trial":
            design, n_participants = "pooled", int(family["participant"].nunique())
            results = compare_groups({g: family.loc[family["condition"] == g, "value"].to_numpy(dtype=float) for g in groups},
                                     settings, comparison.tests)
            n_obs = len(family)
        else:
            values = participant_values(family)
            design, n_participants, results = _participant_tests(values, groups, comparison.tests, settings)
            n_obs = len(values)
        for result in results:
            if math.isfinite(result.p_value) and not math.isfinite(result.p_adjusted):
                result.p_adjusted = result.p_value
            rows.append({"comparison": comparison.name, "metric": metric, "unit": comparison.unit, "design": design,
                         "participants": n_participants, "observations": n_obs, **asdict(result)})
    tests = pd.DataFrame(rows, columns=list(COMPARISON_TESTS_COLUMNS))
    source = participant_values(pooled) if comparison.unit == "participant" else pooled
    summary = summarize(source.assign(task=comparison.name, cohort=POOLED), ddof=ddof) if not source.empty else pd.DataFrame()
    if not summary.empty:
        counts = source.groupby(["metric", "condition"])["participant"].nunique()
        summary["participants"] = [int(counts.get((m, g), 0)) for m, g in zip(summary["metric"], summary["group"])]
        summary = summary.rename(columns={"task": "comparison"}).drop(columns=["cohort"])
    summary = summary.reindex(columns=list(COMPARISON_SUMMARY_COLUMNS))
    return ComparisonResult(tests=tests, summary=summary, observations=pooled, notes=notes)


def run_comparisons(observations: pd.DataFrame, plan: AnalysisPlan, settings: StatSettings = StatSettings(), *, ddof: int = 1) -> dict[str, ComparisonResult]:
    """Every comparison of ``plan``, by name."""
    return {c.name: run_comparison(observations, c, settings, ddof=ddof) for c in plan.comparisons}
