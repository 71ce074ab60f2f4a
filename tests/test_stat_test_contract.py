"""Contract tests over every registered statistical test (dm_control suite style).

Every test: its function resolves and, on well-behaved data, returns rows named after it in the
shape of its kind (one row for a two-group or omnibus test, one per pair for a post-hoc test) with
p-values in [0, 1], identically on a second run; its label, mark, omnibus and plan name are
consistent; the design validator accepts its plan name for the right units, and the analysis
runs it under that name. A new entry in ``analysis/stat_tests.py`` is covered here without a new test.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats

from analysis.design import PARTICIPANT_TESTS, TRIAL_TESTS, parse_plan
from analysis.errors import AnalysisError
from analysis.stat_settings import StatSettings
from analysis.stat_tests import (
    POST_HOC_OMNIBUS,
    STAT_TESTS,
    TEST_LABELS,
    TEST_MARKS,
    StatTest,
    by_plan_name,
    participant_default,
    plan_names,
    post_hoc_of,
    stat_tests,
)
from analysis.stats import StatResult, compare_groups
from server.kernel.errors import UnknownNameError

NAMES = STAT_TESTS.names()


def sample_groups(test: StatTest, seed: int) -> dict[str, np.ndarray]:
    """Groups every test is defined on: 2 for a two-group test, 3 otherwise, each 12 normal
    quantiles shifted apart (so Shapiro-Wilk passes); a paired test's participants keep their
    order, with a little noise on each, an unpaired test's are shuffled."""
    rng = np.random.default_rng(seed)
    count = 2 if test.kind == "two_group" else 3
    quantiles = stats.norm.ppf((np.arange(12) + 0.5) / 12)
    if test.paired:
        return {f"g{k}": quantiles + 0.8 * k + rng.normal(0.0, 0.3, 12) for k in range(count)}
    return {f"g{k}": rng.permutation(quantiles) + 0.8 * k for k in range(count)}


@pytest.mark.parametrize("name", NAMES)
def test_function_returns_rows_named_after_the_test(name: str) -> None:
    test = STAT_TESTS.get(name)
    groups = sample_groups(test, seed=3)
    rows = test.run(groups, StatSettings())
    assert all(isinstance(row, StatResult) and row.test == name for row in rows)
    if test.kind == "post_hoc":
        assert [(row.group_a, row.group_b) for row in rows] == list(itertools.combinations(groups, 2))
    elif test.kind == "omnibus":
        assert [(row.group_a, row.group_b) for row in rows] == [("all", "")]
    else:
        assert [(row.group_a, row.group_b) for row in rows] == [("g0", "g1")]
    for row in rows:
        assert 0.0 <= row.p_value <= 1.0, f"{name}: p = {row.p_value} ({row.note})"
        assert row.method and row.method != "not run"


@pytest.mark.parametrize("name", NAMES)
def test_function_is_deterministic(name: str) -> None:
    test = STAT_TESTS.get(name)
    first = test.run(sample_groups(test, seed=5), StatSettings())
    second = test.run(sample_groups(test, seed=5), StatSettings())
    assert first == second


@pytest.mark.parametrize("name", NAMES)
def test_entry_is_consistent(name: str) -> None:
    test = STAT_TESTS.get(name)
    assert test.name == name and TEST_LABELS[name] == test.label and test.label
    assert test.function.count(":") == 1
    assert len(test.mark) <= 1
    if test.kind == "post_hoc":
        omnibus = STAT_TESTS.get(test.omnibus)
        assert omnibus.kind == "omnibus" and omnibus.paired == test.paired
        assert post_hoc_of(omnibus) is test and POST_HOC_OMNIBUS[name] == omnibus.name
        assert test.plan_name == ""
    else:
        assert test.omnibus == "" and test.plan_name
    if test.kind == "omnibus":
        assert sum(t.omnibus == name for t in stat_tests(kind="post_hoc")) == 1


def test_marks_and_plan_names_are_unique() -> None:
    marks = [test.mark for test in STAT_TESTS.values() if test.mark]
    assert len(set(marks)) == len(marks) and list(TEST_MARKS.values()) == marks
    names = [test.plan_name for test in STAT_TESTS.values() if test.plan_name]
    assert len(set(names)) == len(names)
    assert PARTICIPANT_TESTS == plan_names("participant") == tuple(names)


@pytest.mark.parametrize("plan_name", PARTICIPANT_TESTS)
def test_design_accepts_plan_name_for_its_units(plan_name: str) -> None:
    test = by_plan_name(plan_name)
    comparison = {"name": "c", "title": "C", "include": [{"task": "barrier"}], "groups": {"a": ["x"], "b": ["y"]},
                  "metrics": ["success"], "tests": [plan_name]}
    assert parse_plan({"comparisons": [comparison | {"unit": "participant"}]}).comparisons[0].tests == [plan_name]
    if test.paired:
        assert plan_name not in TRIAL_TESTS
        with pytest.raises(AnalysisError, match=f"test\\(s\\) {plan_name} need unit: participant"):
            parse_plan({"comparisons": [comparison | {"unit": "trial"}]})
    else:
        assert parse_plan({"comparisons": [comparison]}).comparisons[0].tests == [plan_name]


@pytest.mark.parametrize("plan_name", TRIAL_TESTS)
def test_compare_groups_runs_an_unpaired_test_by_its_plan_name(plan_name: str) -> None:
    test = by_plan_name(plan_name)
    groups = sample_groups(StatTest("x", "x", "m:f", "omnibus"), seed=7)
    results = compare_groups(groups, StatSettings(), [plan_name])
    expected = {test.name} | ({post_hoc_of(test).name} if test.kind == "omnibus" else set())
    assert {row.test for row in results} == expected
    assert all(math.isfinite(row.p_adjusted) for row in results)


def test_participant_defaults_cover_every_design() -> None:
    for paired, count in itertools.product((False, True), (2, 3)):
        test = participant_default(paired=paired, groups=count)
        assert test.paired == paired and test.kind == ("two_group" if count == 2 else "omnibus")


def test_an_unknown_plan_name_lists_the_known_ones() -> None:
    with pytest.raises(UnknownNameError, match="unknown comparison test 'dunn'; known comparison tests: .*kruskal_dunn"):
        by_plan_name("dunn")
    with pytest.raises(UnknownNameError, match="unknown statistical test 'sign'; known statistical tests: brunner_munzel"):
        STAT_TESTS.get("sign")
