"""Summary statistics and hypothesis tests on long-format observations.

Every test comes from :mod:`scipy.stats` or :mod:`scikit_posthocs`; this module chooses the variant,
guards the degenerate cases and records how each p-value was obtained.

Observations are a long frame with the columns ``task, cohort, metric, condition, value`` (plus any
others, which are ignored). A *family* is one (task, cohort, metric); within it the conditions are
compared:

* every pair of conditions: Mann-Whitney U, Brunner-Munzel, Mood's median test and, where a
  Shapiro-Wilk check passes on both groups, Welch's t-test;
* with three or more conditions: Kruskal-Wallis, then Dunn's test on every pair.

``p_adjusted`` adjusts the p-values of one test over the pairs of its family (Holm by default; the
Dunn rows use the same adjustment, inside :func:`scikit_posthocs.posthoc_dunn`). A family with one
pair, and the Kruskal-Wallis row, have ``p_adjusted == p_value``. A test that is undefined for the
data (a constant sample, all values on one side of the median, too few observations) has an empty
p-value and says why in ``note``; nothing raises.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import math
import re
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
import scikit_posthocs
from scipy import special, stats
from statsmodels.stats.multitest import multipletests

from analysis.options import ADJUST_LABELS
from analysis.stat_settings import StatSettings
from analysis.stat_tests import POST_HOC_OMNIBUS, StatTest, TestName, post_hoc_of, stat_tests

TESTS_COLUMNS: tuple[str, ...] = (
    "task", "cohort", "metric", "test", "group_a", "group_b", "statistic", "p_value", "p_adjusted",
    "method", "alternative", "note",
)
SUMMARY_COLUMNS: tuple[str, ...] = (
    "task", "cohort", "metric", "group", "mean", "median", "std", "min", "max", "q1", "q3", "count",
)
FAMILY_KEYS: tuple[str, ...] = ("task", "cohort", "metric")


def is_bernoulli_metric(metric: str) -> bool:
    """Metrics whose values are 0/1 outcomes; their std is the Bernoulli ``sqrt(p (1 - p))``."""
    return metric == "success" or metric.startswith("outcome.")


@dataclass
class StatResult:
    """One row of ``tests.csv`` (without the family columns)."""

    test: TestName
    group_a: str
    group_b: str
    statistic: float = math.nan
    p_value: float = math.nan
    p_adjusted: float = math.nan
    method: str = ""
    alternative: str = "two-sided"
    note: str = ""


_freeze_depth = 0


@contextlib.contextmanager
def _cheap_gc_collect():
    """Freeze the objects that exist now, so explicit ``gc.collect()`` calls skip them.

    statsmodels' Holm adjustment (also used inside scikit-posthocs) calls ``gc.collect()`` on every
    call; with a full heap each of those costs tens of milliseconds, which dominates a run with
    hundreds of families. Re-entrant: only the outermost use unfreezes.
    """
    global _freeze_depth
    if _freeze_depth == 0:
        gc.freeze()
    _freeze_depth += 1
    try:
        yield
    finally:
        _freeze_depth -= 1
        if _freeze_depth == 0:
            gc.unfreeze()


def _clean(values: Sequence[float] | np.ndarray) -> np.ndarray:
    array = np.asarray(values, dtype=float).ravel()
    return array[np.isfinite(array)]


def _fmt(p: float) -> str:
    return f"{p:.3g}"


def _degenerate_pair(a: np.ndarray, b: np.ndarray, *, minimum: int = 1) -> str:
    """Why a two-sample rank test is undefined for ``a`` and ``b``, or "" if it is defined."""
    if a.size < minimum or b.size < minimum:
        return f"needs at least {minimum} observation(s) per group (got {a.size} and {b.size})"
    pooled = np.concatenate([a, b])
    if np.all(pooled == pooled[0]):
        return f"all values are equal ({pooled[0]:g}); the ranks carry no information"
    return ""


def _caught(messages: list[warnings.WarningMessage]) -> str:
    unique = dict.fromkeys(str(message.message).split("\n")[0] for message in messages)
    return "; ".join(f"scipy warned: {text}" for text in unique)


def mann_whitney(a: Sequence[float], b: Sequence[float], *, group_a: str = "a", group_b: str = "b") -> StatResult:
    """Two-sided Mann-Whitney U test (``scipy.stats.mannwhitneyu``).

    Exact when neither sample has ties and one has at most 8 observations (SciPy's rule), otherwise
    the normal approximation with tie-corrected variance and continuity correction. The statistic is
    U of ``a``.
    """
    x, y = _clean(a), _clean(b)
    result = StatResult("mann_whitney", group_a, group_b)
    reason = _degenerate_pair(x, y)
    if reason:
        result.note = reason
        result.method = "not run"
        return result
    pooled = np.concatenate([x, y])
    ties = np.unique(pooled).size < pooled.size
    exact = not ties and min(x.size, y.size) <= 8
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = stats.mannwhitneyu(x, y, alternative="two-sided", method="exact" if exact else "asymptotic", use_continuity=True)
    result.statistic, result.p_value = float(res.statistic), float(res.pvalue)
    result.method = (
        "exact distribution of U (no ties)"
        if exact
        else "asymptotic normal approximation; tie-corrected variance (mid-ranks); continuity correction"
    )
    result.note = _caught(caught)
    return result


def _brunner_munzel_core(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Studentised rank-mean difference ``(R̄_y - R̄_x) / sqrt(v)`` along the last axis.

    ``v = n_x/(n_x-1) Σ(R_xi - R⁽ˣ⁾_xi - R̄_x + (n_x+1)/2)² + (same for y)`` with pooled ranks R and
    within-group ranks R⁽ˣ⁾ (mid-ranks for ties). Where ``v < 1e-6`` (no overlap between the
    groups) it is floored at ``1e-5``, as in the R package brunnermunzel, so complete separation is
    the most extreme value rather than a division by zero. Returns (statistic, floored).
    """
    nx, ny = x.shape[-1], y.shape[-1]
    pooled_ranks = stats.rankdata(np.concatenate([x, y], axis=-1), axis=-1)
    ranks_x, ranks_y = pooled_ranks[..., :nx], pooled_ranks[..., nx:]
    mean_x, mean_y = ranks_x.mean(axis=-1), ranks_y.mean(axis=-1)
    within_x, within_y = stats.rankdata(x, axis=-1), stats.rankdata(y, axis=-1)
    var_x = ((ranks_x - within_x - mean_x[..., None] + (nx + 1) / 2) ** 2).sum(axis=-1)
    var_y = ((ranks_y - within_y - mean_y[..., None] + (ny + 1) / 2) ** 2).sum(axis=-1)
    v = nx / (nx - 1) * var_x + ny / (ny - 1) * var_y
    floored = v < 1e-6
    v = np.where(floored, 1e-5, v)
    return (mean_y - mean_x) / np.sqrt(v), floored


def brunner_munzel_permutation(
    a: Sequence[float], b: Sequence[float], *, exact_limit: int = 50_000, resamples: int = 9_999, seed: int = 0
) -> tuple[float, float, str]:
    """Studentised permutation Brunner-Munzel test (Neubert & Brunner 2007), two-sided.

    ``scipy.stats.permutation_test`` permutes the group labels of the pooled sample and compares
    ``|W|`` of every split with the observed ``|W|`` (the p-value counts the observed split, as the R
    package brunnermunzel does). All splits are enumerated when there are at most ``exact_limit``;
    otherwise ``resamples`` random splits are drawn with ``seed``. The pair is put in a canonical
    order first, so swapping the groups gives the same p-value in both modes.

    Returns:
        (W, p-value, method description); W is the Brunner-Munzel statistic of ``a`` vs ``b`` on
        SciPy's scale (positive when ``b`` tends to be larger), ±inf when the groups do not overlap.
    """
    x, y = _clean(a), _clean(b)
    nx, ny = x.size, y.size
    core, floored = _brunner_munzel_core(x, y)
    # with zero rank variance the statistic is unbounded; report ±inf rather than the floored value
    statistic = math.copysign(math.inf, float(core)) if bool(floored) else float(nx * ny / (nx + ny) * core)
    first, second = sorted([x, y], key=lambda values: (values.size, tuple(np.sort(values))))

    def absolute(u: np.ndarray, v: np.ndarray, axis: int = -1) -> np.ndarray:
        return np.abs(_brunner_munzel_core(np.moveaxis(u, axis, -1), np.moveaxis(v, axis, -1))[0])

    n_splits = int(special.comb(nx + ny, nx, exact=True))
    exact = n_splits <= exact_limit
    res = stats.permutation_test(
        (first, second),
        absolute,
        permutation_type="independent",
        vectorized=True,
        n_resamples=np.inf if exact else resamples,
        alternative="greater",
        batch=50_000,
        rng=np.random.default_rng(seed),
    )
    how = f"exact over all {n_splits} splits" if exact else f"Monte Carlo, {resamples} resamples (seed {seed})"
    method = f"studentized permutation test (Neubert & Brunner 2007), {how}; mid-ranks for ties"
    if bool(floored):
        method += "; zero rank variance (no overlap) floored at 1e-5 as in R brunnermunzel"
    return statistic, float(res.pvalue), method


def brunner_munzel(
    a: Sequence[float],
    b: Sequence[float],
    *,
    group_a: str = "a",
    group_b: str = "b",
    settings: StatSettings = StatSettings(),
) -> StatResult:
    """Two-sided Brunner-Munzel test.

    With at least ``settings.permutation_below`` observations in each group this is
    ``scipy.stats.brunnermunzel`` (t approximation with Satterthwaite df); with fewer, or when the t
    approximation is undefined because the rank variance is zero, it is
    :func:`brunner_munzel_permutation`. ``method`` says which.
    """
    x, y = _clean(a), _clean(b)
    result = StatResult("brunner_munzel", group_a, group_b)
    reason = _degenerate_pair(x, y, minimum=2)
    if reason:
        result.note, result.method = reason, "not run"
        return result
    notes = []
    if min(x.size, y.size) >= settings.permutation_below:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = stats.brunnermunzel(x, y, alternative="two-sided", distribution="t")
        if math.isfinite(res.statistic) and math.isfinite(res.pvalue):
            result.statistic, result.p_value = float(res.statistic), float(res.pvalue)
            result.method = "asymptotic t approximation (Satterthwaite df); mid-ranks for ties"
            result.note = _caught(caught)
            return result
        notes.append("the t approximation is undefined (zero rank variance); used the permutation version")
    else:
        notes.append(f"a group has fewer than {settings.permutation_below} observations; used the permutation version")
    result.statistic, result.p_value, result.method = brunner_munzel_permutation(
        x, y, exact_limit=settings.exact_limit, resamples=settings.resamples, seed=settings.seed
    )
    result.note = "; ".join(notes)
    return result


def mood_median(a: Sequence[float], b: Sequence[float], *, group_a: str = "a", group_b: str = "b") -> StatResult:
    """Mood's median test (``scipy.stats.median_test``): Pearson chi-square on the 2×2 table of
    counts above / at-or-below the grand median, with Yates' continuity correction."""
    x, y = _clean(a), _clean(b)
    result = StatResult("mood_median", group_a, group_b)
    result.method = "Pearson chi-square on the 2x2 table above/below the grand median; Yates continuity correction; values equal to the median count as below"
    reason = _degenerate_pair(x, y)
    if reason:
        result.note, result.method = reason, "not run"
        return result
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            res = stats.median_test(x, y, ties="below", correction=True, lambda_="pearson")
        except ValueError as exc:  # e.g. every value at or below the grand median
            result.note = f"undefined: {exc}"
            return result
    result.statistic, result.p_value = float(res.statistic), float(res.pvalue)
    result.note = _caught(caught)
    return result


def welch_t(
    a: Sequence[float], b: Sequence[float], *, group_a: str = "a", group_b: str = "b", alpha: float = 0.05
) -> StatResult:
    """Welch's t-test (``scipy.stats.ttest_ind(equal_var=False)``), run only where a Shapiro-Wilk
    test does not reject normality (p > ``alpha``) in either group; ``note`` records the check."""
    x, y = _clean(a), _clean(b)
    result = StatResult("welch_t", group_a, group_b)
    result.method = "Welch t-test (unequal variances, Welch-Satterthwaite df)"
    if min(x.size, y.size) < 3:
        result.note = f"not run: Shapiro-Wilk needs at least 3 observations per group (got {x.size} and {y.size})"
        return result
    for name, values in ((group_a, x), (group_b, y)):
        if np.all(values == values[0]):
            result.note = f"not run: {name} is constant ({values[0]:g}), so normality cannot be checked"
            return result
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        p_x, p_y = float(stats.shapiro(x).pvalue), float(stats.shapiro(y).pvalue)
    shapiro = f"Shapiro-Wilk p = {_fmt(p_x)} ({group_a}), {_fmt(p_y)} ({group_b})"
    if not (p_x > alpha and p_y > alpha):
        result.note = f"not run: normality rejected, {shapiro}, alpha = {alpha:g}"
        return result
    with warnings.catch_warnings(record=True) as more:
        warnings.simplefilter("always")
        res = stats.ttest_ind(x, y, equal_var=False, alternative="two-sided")
    result.statistic, result.p_value = float(res.statistic), float(res.pvalue)
    result.note = "; ".join(filter(None, [f"normality check passed: {shapiro} > alpha = {alpha:g}", _caught(caught + more)]))
    return result


def _degenerate_groups(groups: Mapping[str, np.ndarray]) -> str:
    if len(groups) < 2:
        return "needs at least two groups with observations"
    pooled = np.concatenate(list(groups.values()))
    if np.all(pooled == pooled[0]):
        return f"all values are equal ({pooled[0]:g}); the ranks carry no information"
    return ""


def _sizes(groups: Mapping[str, np.ndarray]) -> str:
    return "groups: " + ", ".join(f"{name} (n={values.size})" for name, values in groups.items())


def kruskal_wallis(groups: Mapping[str, Sequence[float]]) -> StatResult:
    """Kruskal-Wallis H test (``scipy.stats.kruskal``): chi-square approximation with k - 1 df and
    the tie correction of H. ``group_a`` is "all"."""
    clean = {name: _clean(values) for name, values in groups.items()}
    clean = {name: values for name, values in clean.items() if values.size}
    result = StatResult("kruskal", "all", "", alternative="omnibus")
    reason = _degenerate_groups(clean)
    if reason:
        result.note, result.method = f"{reason}; {_sizes(clean)}", "not run"
        return result
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = stats.kruskal(*clean.values())
    result.statistic, result.p_value, result.p_adjusted = float(res.statistic), float(res.pvalue), float(res.pvalue)
    result.method = f"asymptotic chi-square with {len(clean) - 1} df; H corrected for ties; single omnibus test, p_adjusted = p_value"
    result.note = "; ".join(filter(None, [_sizes(clean), _caught(caught)]))
    return result


@_cheap_gc_collect()
def dunn(groups: Mapping[str, Sequence[float]], *, adjust: str = "holm") -> list[StatResult]:
    """Dunn's test on every pair (``scikit_posthocs.posthoc_dunn``), two-sided.

    ``p_value`` is unadjusted, ``p_adjusted`` uses ``adjust`` over the k(k-1)/2 pairs. The statistic
    is Dunn's z, its size recovered from the two-sided p-value and its sign that of the mean-rank
    difference (positive when ``group_b`` ranks higher).
    """
    clean = {name: _clean(values) for name, values in groups.items()}
    clean = {name: values for name, values in clean.items() if values.size}
    pairs = list(itertools.combinations(clean, 2))
    adjust_text = ADJUST_LABELS[adjust] if adjust != "none" else "no adjustment"
    method = f"asymptotic normal z on mean ranks with tie correction (Glantz 2012); p_adjusted: {adjust_text} over {len(pairs)} pairs"
    reason = _degenerate_groups(clean)
    if reason:
        return [StatResult("dunn", a, b, method="not run", note=reason) for a, b in pairs]
    frame = pd.DataFrame(
        {"value": np.concatenate(list(clean.values())), "group": np.repeat(list(clean), [v.size for v in clean.values()])}
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        raw = scikit_posthocs.posthoc_dunn(frame, val_col="value", group_col="group", p_adjust=None)
        adjusted = raw if adjust == "none" else scikit_posthocs.posthoc_dunn(frame, val_col="value", group_col="group", p_adjust=adjust)
    mean_rank = pd.Series(stats.rankdata(frame["value"]), index=frame.index).groupby(frame["group"]).mean()
    results = []
    for a, b in pairs:
        p, p_adj = float(raw.loc[a, b]), float(adjusted.loc[a, b])
        z = math.copysign(float(stats.norm.isf(p / 2)), mean_rank[b] - mean_rank[a]) if p > 0 else math.nan
        results.append(StatResult("dunn", a, b, statistic=z, p_value=p, p_adjusted=p_adj, method=method, note=_caught(caught)))
    return results


@_cheap_gc_collect()
def adjust_pvalues(p_values: Sequence[float], method: str) -> tuple[np.ndarray, str]:
    """Adjust the finite p-values with ``statsmodels.stats.multitest.multipletests``.

    Returns:
        (adjusted p-values, NaN where the input is NaN; a description for ``method``).
    """
    p = np.asarray(p_values, dtype=float)
    adjusted = p.copy()
    finite = np.isfinite(p)
    count = int(finite.sum())
    if method == "none":
        return adjusted, "p_adjusted = p_value (no adjustment)"
    if count <= 1:
        return adjusted, "p_adjusted = p_value (single comparison)"
    adjusted[finite] = multipletests(p[finite], method=method)[1]
    return adjusted, f"p_adjusted: {ADJUST_LABELS[method]} over {count} pairs"


def compare_groups(
    groups: Mapping[str, Sequence[float]], settings: StatSettings = StatSettings(), tests: Sequence[str] | None = None
) -> list[StatResult]:
    """Every unpaired test of one family: the two-group tests, then the omnibus tests with their post-hoc tests.

    Args:
        groups: Condition name -> observations (NaN are dropped), in display order.
        settings: Test settings.
        tests: Only these plan names (:attr:`StatTest.plan_name`): two-group tests, and an omnibus
            test with its post-hoc test ("kruskal_dunn") at any number of groups. Default: every
            ``trial_default`` test, the omnibus ones at three groups or more.
    """
    names = list(groups)
    results: list[StatResult] = []
    for test in stat_tests(kind="two_group", paired=False):
        if test.trial_default if tests is None else test.plan_name in tests:
            results.extend(_every_pair(test, groups, names, settings))
    for test in stat_tests(kind="omnibus", paired=False):
        if (test.trial_default and len(names) >= 3) if tests is None else (test.plan_name in tests and len(names) >= 2):
            results.extend(run_omnibus(test, groups, settings))
    return results


def _every_pair(test: StatTest, groups: Mapping[str, Sequence[float]], names: list[str], settings: StatSettings) -> list[StatResult]:
    """A two-group test on every pair of groups, its p-values adjusted over the pairs."""
    rows = [row for a, b in itertools.combinations(names, 2) for row in test.run({a: groups[a], b: groups[b]}, settings)]
    adjusted, how = adjust_pvalues([row.p_value for row in rows], settings.adjust)
    for row, p_adj in zip(rows, adjusted):
        row.p_adjusted = float(p_adj)
        if math.isfinite(row.p_value):
            row.method = f"{row.method}; {how}"
    return rows


def run_omnibus(test: StatTest, groups: Mapping[str, Sequence[float]], settings: StatSettings) -> list[StatResult]:
    """An omnibus test, then its post-hoc test on every pair (each row noting when the omnibus test
    is not significant; none when the omnibus test has no p-value and ``post_hoc_needs_p``)."""
    [omnibus] = test.run(groups, settings)
    post_hoc = [] if test.post_hoc_needs_p and not math.isfinite(omnibus.p_value) else post_hoc_of(test).run(groups, settings)
    mark_unused_post_hoc(omnibus, post_hoc, settings.alpha, test.label)
    return [omnibus, *post_hoc]


def _pair(groups: Mapping[str, Sequence[float]]) -> dict:
    """The two groups of a two-group test as the keyword arguments of its function."""
    (group_a, a), (group_b, b) = groups.items()
    return {"a": a, "b": b, "group_a": group_a, "group_b": group_b}


# The registered functions (:mod:`analysis.stat_tests`): groups and settings in, rows out.
def run_mann_whitney(groups: Mapping[str, Sequence[float]], settings: StatSettings) -> list[StatResult]:
    return [mann_whitney(**_pair(groups))]


def run_brunner_munzel(groups: Mapping[str, Sequence[float]], settings: StatSettings) -> list[StatResult]:
    return [brunner_munzel(**_pair(groups), settings=settings)]


def run_mood_median(groups: Mapping[str, Sequence[float]], settings: StatSettings) -> list[StatResult]:
    return [mood_median(**_pair(groups))]


def run_welch_t(groups: Mapping[str, Sequence[float]], settings: StatSettings) -> list[StatResult]:
    return [welch_t(**_pair(groups), alpha=settings.alpha)]


def run_kruskal_wallis(groups: Mapping[str, Sequence[float]], settings: StatSettings) -> list[StatResult]:
    return [kruskal_wallis(groups)]


def run_dunn(groups: Mapping[str, Sequence[float]], settings: StatSettings) -> list[StatResult]:
    return dunn(groups, adjust=settings.adjust)


def ordered_conditions(values: pd.Series) -> list[str]:
    """The distinct conditions in display order: natural sort ("map2" before "map10")."""
    return sorted(values.dropna().astype(str).unique(), key=_natural_key)


def _natural_key(text: str) -> list:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", text)]


def compare_conditions(observations: pd.DataFrame, settings: StatSettings = StatSettings()) -> pd.DataFrame:
    """Run :func:`compare_groups` for every (task, cohort, metric) with at least two conditions.

    Args:
        observations: Long frame with ``task, cohort, metric, condition, value``.
        settings: Test settings.

    Returns:
        Tidy frame with the columns :data:`TESTS_COLUMNS`.
    """
    rows = []
    with _cheap_gc_collect():
        for (task, cohort, metric), family in observations.groupby(list(FAMILY_KEYS), sort=False):
            family = family[np.isfinite(family["value"].to_numpy(dtype=float))]
            conditions = ordered_conditions(family["condition"])
            if len(conditions) < 2:
                continue
            groups = {c: family.loc[family["condition"] == c, "value"].to_numpy(dtype=float) for c in conditions}
            for result in compare_groups(groups, settings):
                rows.append({"task": task, "cohort": cohort, "metric": metric, **asdict(result)})
    frame = pd.DataFrame(rows, columns=list(TESTS_COLUMNS))
    return frame


def mark_unused_post_hoc(omnibus: StatResult, post_hoc: list[StatResult], alpha: float, label: str) -> None:
    """Note on each post-hoc row that it does not count when its omnibus test is not significant."""
    if math.isfinite(omnibus.p_value) and omnibus.p_value >= alpha:
        for row in post_hoc:
            row.note = "; ".join(filter(None, [f"{label} not significant (p = {_fmt(omnibus.p_value)}); post-hoc result not used for marks", row.note]))


def significant(tests: pd.DataFrame, alpha: float) -> pd.Series:
    """Which rows of ``tests`` are significant: ``p_adjusted < alpha``; a post-hoc row (Dunn,
    Conover) also needs its family's omnibus test (Kruskal-Wallis, Friedman) to be significant."""
    p = tests["p_adjusted"].where(tests["p_adjusted"].notna(), tests["p_value"]).astype(float)
    hit = p < alpha
    for post_hoc, omnibus_test in POST_HOC_OMNIBUS.items():
        is_post_hoc = tests["test"] == post_hoc
        if not is_post_hoc.any():
            continue
        omnibus_p = tests[tests["test"] == omnibus_test].set_index(list(FAMILY_KEYS))["p_value"].astype(float)
        family_index = pd.MultiIndex.from_frame(tests.loc[is_post_hoc, list(FAMILY_KEYS)])
        omnibus = omnibus_p.reindex(family_index).to_numpy()
        hit.loc[is_post_hoc] = hit.loc[is_post_hoc].to_numpy() & (omnibus < alpha)
    return hit.fillna(False).astype(bool)


def describe(values: Sequence[float], *, ddof: int = 1, bernoulli: bool = False) -> dict[str, float]:
    """Mean, median, std, min, max, q1, q3 and count of the finite values.

    ``std`` uses ``ddof`` (1: sample, 0: population, as in the thesis's tables), except for 0/1
    outcomes (``bernoulli=True``), whose std is ``sqrt(p (1 - p))``. Quartiles interpolate linearly
    (``numpy.percentile(method="linear")``, R type 7).
    """
    x = _clean(values)
    n = x.size
    if n == 0:
        return dict.fromkeys(("mean", "median", "std", "min", "max", "q1", "q3"), math.nan) | {"count": 0}
    mean = float(x.mean())
    if bernoulli:
        std = math.sqrt(max(mean * (1 - mean), 0.0))
    else:
        std = float(x.std(ddof=ddof)) if n > ddof else math.nan
    q1, median, q3 = (float(q) for q in np.percentile(x, [25, 50, 75], method="linear"))
    return {"mean": mean, "median": median, "std": std, "min": float(x.min()), "max": float(x.max()), "q1": q1, "q3": q3, "count": n}


def summarize(observations: pd.DataFrame, *, ddof: int = 1) -> pd.DataFrame:
    """One row per (task, cohort, metric, condition) with :func:`describe` of its values.

    Returns:
        Tidy frame with the columns :data:`SUMMARY_COLUMNS` (``group`` is the condition).
    """
    rows = []
    for (task, cohort, metric), family in observations.groupby(list(FAMILY_KEYS), sort=False):
        for condition in ordered_conditions(family["condition"]):
            values = family.loc[family["condition"] == condition, "value"].to_numpy(dtype=float)
            stats_row = describe(values, ddof=ddof, bernoulli=is_bernoulli_metric(str(metric)))
            rows.append({"task": task, "cohort": cohort, "metric": metric, "group": condition, **stats_row})
    return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))
