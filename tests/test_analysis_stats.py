"""Hypothesis tests, adjustments and summary statistics (analysis.stats, analysis.tables)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats as scipy_stats

from analysis.stats import (
    StatSettings,
    adjust_pvalues,
    brunner_munzel,
    brunner_munzel_permutation,
    compare_conditions,
    compare_groups,
    describe,
    dunn,
    kruskal_wallis,
    mann_whitney,
    mood_median,
    significant,
    summarize,
    welch_t,
)
from analysis.tables import family_marks, latex_escape

# --- published reference values --------------------------------------------------------------------


def test_brunner_munzel_matches_the_scipy_documentation_example():
    # scipy.stats.brunnermunzel docstring:
    #   >>> x1 = [1,2,1,1,1,1,1,1,1,1,2,4,1,1]; x2 = [3,3,4,3,1,2,3,1,1,5,4]
    #   >>> w, p_value = stats.brunnermunzel(x1, x2)  -> 3.1374674823029505, 0.0057862086661515377
    # Both groups have at least 10 observations, so the t approximation is used.
    result = brunner_munzel([1, 2, 1, 1, 1, 1, 1, 1, 1, 1, 2, 4, 1, 1], [3, 3, 4, 3, 1, 2, 3, 1, 1, 5, 4])
    assert result.statistic == pytest.approx(3.1374674823029505, rel=1e-12)
    assert result.p_value == pytest.approx(0.0057862086661515377, rel=1e-9)
    assert result.method.startswith("asymptotic t approximation")


def test_brunner_munzel_permutation_matches_the_r_package_example():
    # R package brunnermunzel, ?brunnermunzel.permutation.test (Hollander & Wolfe 1973, 29f.):
    #   x <- c(1.83, 0.50, 1.62, 2.48, 1.68, 1.88, 1.55, 3.06, 1.30)
    #   y <- c(0.878, 0.647, 0.598, 2.05, 1.06, 1.29, 1.06, 3.14, 1.29)
    #   brunnermunzel.permutation.test(x, y)   ->  p-value = 0.158
    # All 48620 splits are enumerated. The split count is 7688 here: scipy.stats.permutation_test
    # counts statistics equal to the observed one up to round-off, while R compares doubles exactly
    # (with tied data some equal splits then fall below), which is why R's 0.158 is 7682/48620.
    x = [1.83, 0.50, 1.62, 2.48, 1.68, 1.88, 1.55, 3.06, 1.30]
    y = [0.878, 0.647, 0.598, 2.05, 1.06, 1.29, 1.06, 3.14, 1.29]
    result = brunner_munzel(x, y)  # 9 observations per group: the permutation version
    assert round(result.p_value, 3) == 0.158
    assert result.p_value * 48620 == pytest.approx(7688)
    assert "exact over all 48620 splits" in result.method
    assert "fewer than 10 observations" in result.note
    # the reported statistic is scipy's W
    assert result.statistic == pytest.approx(scipy_stats.brunnermunzel(x, y).statistic)


def test_kruskal_wallis_matches_the_scipy_documentation_examples():
    # scipy.stats.kruskal docstring:
    #   >>> stats.kruskal([1, 3, 5, 7, 9], [2, 4, 6, 8, 10])  -> statistic=0.2727272727272734, pvalue=0.6015081344405895
    #   >>> stats.kruskal([1, 1, 1], [2, 2, 2], [2, 2])       -> statistic=7.0, pvalue=0.0301973834223185
    first = kruskal_wallis({"x": [1, 3, 5, 7, 9], "y": [2, 4, 6, 8, 10]})
    assert (first.statistic, first.p_value) == pytest.approx((0.2727272727272734, 0.6015081344405895))
    ties = kruskal_wallis({"x": [1, 1, 1], "y": [2, 2, 2], "z": [2, 2]})
    assert (ties.statistic, ties.p_value) == pytest.approx((7.0, 0.0301973834223185))
    assert ties.alternative == "omnibus" and "corrected for ties" in ties.method


def test_dunn_matches_the_scikit_posthocs_documented_example_with_holm():
    # scikit-posthocs posthoc_dunn docstring example:
    #   >>> x = [[1,2,3,5,1], [12,31,54, np.nan], [10,12,6,74,11]]
    #   >>> sp.posthoc_dunn(x, p_adjust = 'holm')
    # scikit-posthocs 0.17 returns 0.017243 (1-2), 0.040619 (1-3), 0.451954 (2-3). By hand (13 values,
    # mean ranks 3, 10.833, 8.7; two tied pairs, tie term 12 / (12 * 12)): z = 2.7618, 2.3206, 0.7522,
    # two-sided p = 0.0057477, 0.0203096, 0.451954; Holm multiplies by 3, 2, 1.
    results = dunn({"1": [1, 2, 3, 5, 1], "2": [12, 31, 54, np.nan], "3": [10, 12, 6, 74, 11]}, adjust="holm")
    by_pair = {(r.group_a, r.group_b): r for r in results}
    assert by_pair["1", "2"].p_adjusted == pytest.approx(0.017242969760232423, rel=1e-9)
    assert by_pair["1", "3"].p_adjusted == pytest.approx(0.04061924697521358, rel=1e-9)
    assert by_pair["2", "3"].p_adjusted == pytest.approx(0.45195436926737886, rel=1e-9)
    assert by_pair["1", "2"].p_value == pytest.approx(0.0057476565867441405, rel=1e-9)
    assert by_pair["1", "2"].statistic == pytest.approx(2.7618, abs=1e-4)  # group 2 ranks higher
    assert by_pair["2", "3"].statistic == pytest.approx(-0.7522, abs=1e-4)
    assert "Holm over 3 pairs" in by_pair["1", "2"].method


def test_mann_whitney_matches_the_scipy_documentation_example():
    # scipy.stats.mannwhitneyu docstring: males = [19, 22, 16, 29, 24], females = [20, 11, 17, 12]
    #   >>> U1, p = mannwhitneyu(males, females, method="exact")  -> 17.0, 0.1111111111111111
    result = mann_whitney([19, 22, 16, 29, 24], [20, 11, 17, 12])
    assert (result.statistic, result.p_value) == pytest.approx((17.0, 0.1111111111111111))
    assert result.method == "exact distribution of U (no ties)"
    tied = mann_whitney([1, 2, 2, 3], [2, 3, 4, 4])
    assert tied.method.startswith("asymptotic normal approximation; tie-corrected")


# --- degenerate data ------------------------------------------------------------------------------


def test_constant_data_leaves_every_p_value_empty_with_a_reason():
    results = compare_groups({"a": [3, 3, 3, 3], "b": [3, 3, 3], "c": [3, 3]})
    assert {r.test for r in results} == {"mann_whitney", "brunner_munzel", "mood_median", "welch_t", "kruskal", "dunn"}
    for result in results:
        assert math.isnan(result.p_value), result
        assert result.note, result
    assert any(r.note.startswith("all values are equal (3)") for r in results if r.test == "mann_whitney")
    assert any("a is constant (3)" in r.note for r in results if r.test == "welch_t")


def test_all_values_on_one_side_of_the_median_and_tiny_groups():
    mood = mood_median([1, 2, 2], [2, 2])  # with ties counted below, nothing is above the median 2
    assert math.isnan(mood.p_value) and mood.note == "undefined: All values are below the grand median (2.0)."
    tiny = brunner_munzel([1.0], [2.0, 3.0])
    assert math.isnan(tiny.p_value) and tiny.note == "needs at least 2 observation(s) per group (got 1 and 2)"
    short = welch_t([1.0, 2.0], [2.0, 3.0, 4.0])
    assert math.isnan(short.p_value) and "needs at least 3 observations per group" in short.note
    empty = mann_whitney([], [1.0, 2.0])
    assert math.isnan(empty.p_value) and "got 0 and 2" in empty.note


def test_separated_groups_fall_back_to_the_permutation_brunner_munzel():
    result = brunner_munzel(list(range(10)), list(range(20, 30)))
    assert result.statistic == math.inf
    # Monte Carlo: (hits + 1) / (9999 + 1); only the 2 fully separated splits of C(20, 10) are as extreme
    assert result.p_value < 1e-3 and (result.p_value * 10_000) == pytest.approx(round(result.p_value * 10_000))
    assert "zero rank variance" in result.note and "Monte Carlo, 9999 resamples (seed 0)" in result.method
    exact = brunner_munzel_permutation([1, 2, 3], [4, 5, 6])
    assert exact[1] == pytest.approx(2 / 20)  # the two fully separated splits out of C(6, 3)


def test_welch_t_runs_only_where_shapiro_wilk_passes():
    rng = np.random.default_rng(3)
    normal_a = scipy_stats.norm.ppf((np.arange(30) + 0.5) / 30)  # normal quantiles: Shapiro-Wilk passes
    normal_b = rng.permutation(normal_a * 1.5 + 1)
    run = welch_t(normal_a, normal_b, group_a="A", group_b="B")
    expected = scipy_stats.ttest_ind(normal_a, normal_b, equal_var=False)
    assert run.p_value == pytest.approx(expected.pvalue)
    assert run.note.startswith("normality check passed: Shapiro-Wilk p = ")
    skewed = welch_t(rng.exponential(1, 40) ** 3, normal_b, group_a="A", group_b="B")
    assert math.isnan(skewed.p_value)
    assert skewed.note.startswith("not run: normality rejected, Shapiro-Wilk p = ")


# --- properties -----------------------------------------------------------------------------------

likert = st.lists(st.integers(1, 7), min_size=3, max_size=12)
values = st.lists(st.floats(-100, 100, allow_nan=False, width=32), min_size=3, max_size=12)
FAST = StatSettings(resamples=199, exact_limit=2_000)  # keeps the properties quick


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(likert, values))
def test_a_group_compared_with_itself_gives_p_one_and_no_significance(group):
    results = compare_groups({"a": group, "b": list(group), "c": list(group)}, FAST)
    frame = pd.DataFrame([r.__dict__ for r in results]).assign(task="t", cohort="c", metric="m")
    assert not significant(frame, 0.05).any()
    for result in results:
        if len(set(group)) == 1:
            assert math.isnan(result.p_value) and result.note  # constant data: undefined, said why
        elif math.isfinite(result.p_value):
            assert result.p_value == pytest.approx(1.0), result
        else:  # a test undefined for these data (Mood with nothing above the median, Welch on non-normal data)
            assert result.note.startswith(("not run", "undefined")), result


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.tuples(likert, likert), st.tuples(values, values)))
def test_swapping_the_groups_keeps_the_p_values(pair):
    a, b = pair
    forward = {r.test: r for r in compare_groups({"a": a, "b": b}, FAST)}
    backward = {r.test: r for r in compare_groups({"b": b, "a": a}, FAST)}
    assert forward.keys() == backward.keys()
    for test, result in forward.items():
        other = backward[test]
        if math.isnan(result.p_value):
            assert math.isnan(other.p_value)
        else:
            assert other.p_value == pytest.approx(result.p_value, rel=1e-9, abs=1e-12), test


# --- adjustment, significance, marks --------------------------------------------------------------


def test_holm_adjustment_and_its_description():
    adjusted, how = adjust_pvalues([0.01, 0.04, np.nan, 0.03], "holm")
    assert adjusted[:2].tolist() == pytest.approx([0.03, 0.06])
    assert math.isnan(adjusted[2]) and adjusted[3] == pytest.approx(0.06)
    assert how == "p_adjusted: Holm over 3 pairs"
    assert adjust_pvalues([0.01, 0.02], "none")[1] == "p_adjusted = p_value (no adjustment)"
    assert adjust_pvalues([0.01], "holm")[1] == "p_adjusted = p_value (single comparison)"


def _family(rows: list[tuple]) -> pd.DataFrame:
    frame = pd.DataFrame(rows, columns=["test", "group_a", "group_b", "p_value", "p_adjusted"])
    return frame.assign(task="t", cohort="c", metric="m")


def test_dunn_counts_only_after_a_significant_kruskal_wallis():
    family = _family([("kruskal", "all", "", 0.2, 0.2), ("dunn", "a", "b", 0.001, 0.003), ("mann_whitney", "a", "b", 0.01, 0.01)])
    assert significant(family, 0.05).tolist() == [False, False, True]
    family.loc[0, ["p_value", "p_adjusted"]] = 0.01
    assert significant(family, 0.05).tolist() == [True, True, True]


def test_marks_name_the_test_and_the_conditions():
    two = _family([("mann_whitney", "a", "b", 0.01, 0.01), ("mood_median", "a", "b", 0.01, 0.2), ("brunner_munzel", "a", "b", 0.01, 0.02)])
    assert family_marks(two.assign(significant=significant(two, 0.05)), ["a", "b"]) == ("W,B", {})
    three = _family([
        ("mann_whitney", "a", "b", 0.01, 0.01), ("mann_whitney", "a", "c", 0.01, 0.01), ("mann_whitney", "b", "c", 0.5, 0.5),
        ("brunner_munzel", "a", "b", 0.01, 0.01), ("kruskal", "all", "", 0.01, 0.01), ("dunn", "a", "c", 0.01, 0.01),
    ])
    shared, marks = family_marks(three.assign(significant=significant(three, 0.05)), ["a", "b", "c"])
    assert shared == "" and marks == {"a": "W:A B:2 D:3", "b": "WB:1", "c": "WD:1"}


def test_latex_escape():
    assert latex_escape("cartesian_ms 50% p < 0.05 ± x & {y}") == r"cartesian\_ms 50\% p $<$ 0.05 $\pm$ x \& \{y\}"


# --- summary statistics ---------------------------------------------------------------------------


def test_std_convention_of_the_brief_and_linear_quartiles():
    # BRIEF: the thesis's StdDev is the population std: nine 7s and one 5 give 0.600, not 0.632
    nine_sevens = [7] * 9 + [5]
    assert f"{describe(nine_sevens, ddof=0)['std']:.3f}" == "0.600"
    assert f"{describe(nine_sevens, ddof=1)['std']:.3f}" == "0.632"
    quartiles = describe([1, 2, 3, 4])
    assert (quartiles["q1"], quartiles["median"], quartiles["q3"]) == (1.75, 2.5, 3.25)
    assert describe([1, 1, 0, 0, np.nan], ddof=1, bernoulli=True) | {} == {
        "mean": 0.5, "median": 0.5, "std": 0.5, "min": 0.0, "max": 1.0, "q1": 0.0, "q3": 1.0, "count": 4
    }


def test_summarize_and_compare_conditions_are_tidy():
    obs = pd.DataFrame({
        "task": "t", "cohort": "c",
        "metric": ["success"] * 6 + ["duration_s"] * 6,
        "condition": ["a", "a", "a", "b", "b", "b"] * 2,
        "value": [1, 1, 0, 0, 0, 1, 10.0, 12.0, 11.0, 20.0, 22.0, 25.0],
    })
    summary = summarize(obs, ddof=0)
    assert list(summary.columns) == ["task", "cohort", "metric", "group", "mean", "median", "std", "min", "max", "q1", "q3", "count"]
    success_a = summary[(summary["metric"] == "success") & (summary["group"] == "a")].iloc[0]
    assert success_a["std"] == pytest.approx(math.sqrt(2 / 9))  # Bernoulli, whatever the ddof
    duration_b = summary[(summary["metric"] == "duration_s") & (summary["group"] == "b")].iloc[0]
    assert duration_b["std"] == pytest.approx(np.std([20, 22, 25]))
    tests = compare_conditions(obs)
    assert list(tests.columns) == ["task", "cohort", "metric", "test", "group_a", "group_b", "statistic", "p_value", "p_adjusted", "method", "alternative", "note"]
    assert sorted(tests["test"].unique()) == ["brunner_munzel", "mann_whitney", "mood_median", "welch_t"]
    assert (tests["alternative"] == "two-sided").all()


def test_thesis_conventions_preset_and_explicit_overrides():
    from analysis.errors import AnalysisError
    from analysis.options import make_options

    default, thesis = make_options(), make_options(conventions="thesis")
    assert (default.ddof, default.adjust, default.permutation_below) == (1, "holm", 10)
    assert (thesis.ddof, thesis.adjust, thesis.permutation_below) == (0, "none", 0)
    assert thesis.settings().permutation_below == 0
    assert make_options(conventions="thesis", adjust="holm").adjust == "holm"
    with pytest.raises(AnalysisError, match="unknown conventions 'paper'; known: default, thesis"):
        make_options(conventions="paper")


def test_thesis_conventions_use_the_asymptotic_brunner_munzel_on_small_groups():
    """B.20 compares 8 against 9 participants: the thesis's p is scipy's t approximation."""
    rng = np.random.default_rng(3)
    a, b = rng.normal(0.0, 1.0, 8), rng.normal(0.8, 1.0, 9)
    asymptotic = brunner_munzel(a, b, settings=StatSettings(permutation_below=0))
    assert asymptotic.method.startswith("asymptotic t approximation")
    assert asymptotic.p_value == pytest.approx(scipy_stats.brunnermunzel(a, b).pvalue)
    permuted = brunner_munzel(a, b, settings=StatSettings())
    assert permuted.method.startswith("studentized permutation test")
    assert permuted.p_value != pytest.approx(asymptotic.p_value)
