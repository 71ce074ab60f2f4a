"""Per-participant tests: one value per participant and condition, paired where the design is.

The thesis tests some measures per trial and some per participant (§4.1.1 tests "the number of
successful trials for each participant"). :func:`participant_values` averages each participant's
non-practice trials per (task, cohort, metric, condition): the success rate, the mean time, the
mean count of resets or mode switches. Survey scores are one per participant and condition
already. :func:`compare_participants` then tests every (task, cohort, metric) family:

* **within-subject** (every participant of the family has a value under every condition): two
  conditions, the Wilcoxon signed-rank test (``scipy.stats.wilcoxon``, two-sided; zero differences
  dropped, Wilcox's convention; exact below 50 pairs without ties, else the normal
  approximation); three or more, Friedman's test (``scipy.stats.friedmanchisquare``) and, on every
  pair, Conover's post-hoc test for Friedman (``scikit_posthocs.posthoc_conover_friedman``, p
  adjusted as the options say), which counts only when Friedman is significant;
* **between-subject** (otherwise): Mann-Whitney U for two conditions; Kruskal-Wallis and Dunn for
  three or more (the functions of :mod:`analysis.stats`).

Every row of ``tests_per_participant.csv`` records its unit (``participant``), its design, the
number of participants, the test and its method.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Mapping
from dataclasses import asdict

import numpy as np
import pandas as pd
import scikit_posthocs
from scipy import stats

from analysis.stat_tests import participant_default
from analysis.stats import FAMILY_KEYS, TESTS_COLUMNS, StatResult, StatSettings, ordered_conditions, run_omnibus

PARTICIPANT_TESTS_COLUMNS: tuple[str, ...] = (*TESTS_COLUMNS[:3], "unit", "design", "participants", *TESTS_COLUMNS[3:])


def participant_values(observations: pd.DataFrame) -> pd.DataFrame:
    """One row per (task, cohort, metric, condition, participant): the mean of the participant's
    trial values (NaN trials left out), and survey values as they are."""
    values = observations[np.isfinite(observations["value"].to_numpy(dtype=float))]
    keys = ["task", "cohort", "metric", "condition", "participant"]
    return values.groupby(keys, sort=False, as_index=False)["value"].mean()


def is_paired(table: pd.DataFrame) -> bool:
    """Whether every participant has a value under every condition (rows: participants)."""
    return len(table) >= 2 and not table.isna().any().any()


def wilcoxon_signed_rank(a: np.ndarray, b: np.ndarray, *, group_a: str, group_b: str) -> StatResult:
    """Two-sided Wilcoxon signed-rank test of paired values ``a`` and ``b``."""
    result = StatResult("wilcoxon", group_a, group_b)
    differences = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    if not np.any(differences != 0):
        result.method, result.note = "not run", "every paired difference is zero"
        return result
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = stats.wilcoxon(a, b, zero_method="wilcox", alternative="two-sided", method="auto")
    result.statistic, result.p_value = float(res.statistic), float(res.pvalue)
    n = int(np.count_nonzero(differences))
    result.method = f"signed-rank, {n} non-zero differences (zeros dropped); exact or normal approximation as scipy's method='auto'"
    return result


def friedman(table: pd.DataFrame) -> StatResult:
    """Friedman's test on a participants × conditions table."""
    result = StatResult("friedman", "all", "", alternative="omnibus")
    if table.shape[0] < 2 or np.unique(table.to_numpy(dtype=float)).size < 2:
        result.method, result.note = "not run", "fewer than two participants or every value equal"
        return result
    res = stats.friedmanchisquare(*(table[c].to_numpy(dtype=float) for c in table.columns))
    result.statistic, result.p_value, result.p_adjusted = float(res.statistic), float(res.pvalue), float(res.pvalue)
    result.method = f"chi-square with {table.shape[1] - 1} df on within-participant ranks; single omnibus test"
    return result


def conover_friedman(table: pd.DataFrame, *, adjust: str) -> list[StatResult]:
    """Conover's post-hoc test for Friedman on every pair of conditions."""
    pairs = list(itertools.combinations(table.columns, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        raw = scikit_posthocs.posthoc_conover_friedman(table.to_numpy(dtype=float), p_adjust=None)
        adjusted = raw if adjust == "none" else scikit_posthocs.posthoc_conover_friedman(table.to_numpy(dtype=float), p_adjust=adjust)
    index = {c: i for i, c in enumerate(table.columns)}
    method = f"Conover's test for Friedman (scikit-posthocs); p_adjusted: {adjust} over {len(pairs)} pairs"
    results = []
    for a, b in pairs:
        p = float(raw.iloc[index[a], index[b]])
        note = "p = 0: every participant ranks the conditions alike, so Conover's statistic is unbounded" if p == 0 else ""
        results.append(StatResult("conover_friedman", a, b, p_value=p, p_adjusted=float(adjusted.iloc[index[a], index[b]]),
                                  method=method, note=note))
    return results


# The registered functions (:mod:`analysis.stat_tests`) of the paired tests: aligned groups in, rows out.
def run_wilcoxon(groups: Mapping[str, np.ndarray], settings: StatSettings) -> list[StatResult]:
    (group_a, a), (group_b, b) = groups.items()
    return [wilcoxon_signed_rank(a, b, group_a=group_a, group_b=group_b)]


def run_friedman(groups: Mapping[str, np.ndarray], settings: StatSettings) -> list[StatResult]:
    return [friedman(pd.DataFrame(dict(groups)))]


def run_conover_friedman(groups: Mapping[str, np.ndarray], settings: StatSettings) -> list[StatResult]:
    return conover_friedman(pd.DataFrame(dict(groups)), adjust=settings.adjust)


def run_default(table: pd.DataFrame, conditions: list[str], settings: StatSettings, *, paired: bool) -> list[StatResult]:
    """The registry's per-participant test for the family: a two-group test for two conditions, an
    omnibus test with its post-hoc test for more; ``table`` has participants as rows."""
    test = participant_default(paired=paired, groups=len(conditions))
    groups = {c: table[c].to_numpy() if paired else table[c].dropna().to_numpy(dtype=float) for c in conditions}
    return test.run(groups, settings) if test.kind == "two_group" else run_omnibus(test, groups, settings)


def family_tests(family: pd.DataFrame, settings: StatSettings) -> tuple[str, int, list[StatResult]]:
    conditions = ordered_conditions(family["condition"])
    table = family.pivot_table(index="participant", columns="condition", values="value", aggfunc="mean")[conditions]
    if is_paired(table):
        return "within", len(table), run_default(table, conditions, settings, paired=True)
    return "between", int(table.notna().any(axis=1).sum()), run_default(table, conditions, settings, paired=False)


def compare_participants(observations: pd.DataFrame, settings: StatSettings = StatSettings()) -> pd.DataFrame:
    """The per-participant tests of every (task, cohort, metric) with two conditions or more.

    Returns:
        A frame with the columns :data:`PARTICIPANT_TESTS_COLUMNS`.
    """
    values = participant_values(observations)
    rows = []
    for (task, cohort, metric), family in values.groupby(list(FAMILY_KEYS), sort=False):
        if family["condition"].nunique() < 2:
            continue
        design, n, results = family_tests(family, settings)
        for result in results:
            if math.isfinite(result.p_value) and not math.isfinite(result.p_adjusted):
                result.p_adjusted = result.p_value  # a single test of its family
            rows.append({"task": task, "cohort": cohort, "metric": metric, "unit": "participant",
                         "design": design, "participants": n, **asdict(result)})
    return pd.DataFrame(rows, columns=list(PARTICIPANT_TESTS_COLUMNS))
