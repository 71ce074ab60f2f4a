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
from analysis.participants import family_tests, is_paired, conover_friedman, friedman, participant_values, wilcoxon_signed_rank
from analysis.stats import TESTS_COLUMNS, StatResult, StatSettings, compare_groups, mark_unused_post_hoc, summarize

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
    unpaired = [t for t in tests if t not in ("wilcoxon", "friedman_conover")]
    if unpaired:
        results += compare_groups({g: table[g].dropna().to_numpy(dtype=float) for g in groups}, settings, unpaired)
    for test in ("wilcoxon", "friedman_conover"):
        if test not in tests:
            continue
        if not paired:
            name = "wilcoxon" if test == "wilcoxon" else "friedman"
            results.append(StatResult(name, groups[0] if name == "wilcoxon" else "all", groups[1] if name == "wilcoxon" else "",
                                      method="not run", note="not every participant has every group, so there is nothing to pair"))
        elif test == "wilcoxon":
            if len(groups) != 2:
                results.append(StatResult("wilcoxon", "all", "", method="not run", note=f"the signed-rank test pairs two groups, this comparison has {len(groups)}"))
            else:
                results.append(wilcoxon_signed_rank(table[groups[0]].to_numpy(), table[groups[1]].to_numpy(), group_a=groups[0], group_b=groups[1]))
        else:
            omnibus = friedman(table)
            post_hoc = conover_friedman(table, adjust=settings.adjust) if math.isfinite(omnibus.p_value) else []
            mark_unused_post_hoc(omnibus, post_hoc, settings.alpha, "Friedman")
            results += [omnibus, *post_hoc]
    return design, n, results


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
