"""The statistical tests the analysis runs: one registry entry per test, carrying everything the
rest of the analysis needs.

A :class:`StatTest` holds the test's name (the ``test`` column of ``tests.csv``), its label for the
report, its one-letter table mark, its kind (a two-group test, an omnibus test over every group, or
a post-hoc test on every pair after an omnibus one), whether it pairs the values of one participant,
the omnibus test a post-hoc one follows, the name by which a protocol's ``analysis:`` block asks
for it (``plan_name``), and whether it runs by default. The design validator
(:mod:`analysis.design`), the per-family tests (:func:`analysis.stats.compare_groups`), the
per-participant tests (:mod:`analysis.participants`), the declared comparisons, the tables and the
report read these entries; none of them lists tests of its own.

This module imports no statistics library, so that validating a protocol (which the server does)
stays cheap: each entry names its function as ``"module:attribute"``, resolved on first use. Every
function has the same signature::

    function(groups: Mapping[str, numpy.ndarray], settings: StatSettings) -> list[StatResult]

``groups`` maps each group name to its observations, in display order; a two-group test gets two
groups and returns one row, an omnibus test returns one row with ``group_a == "all"``, a post-hoc test
one row per pair. For a paired test the arrays are aligned: position i of every group is participant i.

Adding a test is one entry below (and its function); ``tests/test_stat_test_contract.py`` checks
every entry (its function resolves and returns rows named after it, marks are unique, post-hoc tests
follow a registered omnibus test, plan names are unique).
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from server.kernel.errors import UnknownNameError
from server.kernel.registry import Registry

Kind = Literal["two_group", "omnibus", "post_hoc"]
Unit = Literal["trial", "participant"]


@dataclass(frozen=True)
class StatTest:
    """One statistical test.

    Attributes:
        name: The ``test`` column of its rows.
        label: Its name in the report ("Mann-Whitney U").
        function: ``"module:attribute"`` of its function (see the module docstring).
        kind: ``two_group`` (run on every pair of groups, p adjusted over the pairs), ``omnibus`` (one
            test over every group) or ``post_hoc`` (every pair, run after its ``omnibus`` test).
        paired: Whether it needs every participant's value under every group (a within-subject design).
        mark: The one-letter superscript naming it in the tables ("" when it marks nothing).
        omnibus: For a post-hoc test, the omnibus test that must be significant for it to count.
        plan_name: How a comparison's ``tests:`` list names it: its own name for a two-group test, the
            omnibus and its post-hoc test together for an omnibus one ("kruskal_dunn"); "" for a
            post-hoc test, which runs with its omnibus test.
        trial_default: Run on every family of the per-trial tests (an omnibus test at 3 groups or more).
        participant_default: The test of its kind and pairing that the per-participant tests run.
        post_hoc_needs_p: For an omnibus test, run its post-hoc test only when the omnibus one has a
            p-value (otherwise the post-hoc rows record that it was not run).
    """

    name: str
    label: str
    function: str
    kind: Kind
    paired: bool = False
    mark: str = ""
    omnibus: str = ""
    plan_name: str = ""
    trial_default: bool = False
    participant_default: bool = False
    post_hoc_needs_p: bool = False

    def __post_init__(self) -> None:
        if self.kind == "two_group" and not self.plan_name:
            object.__setattr__(self, "plan_name", self.name)

    def run(self, groups, settings) -> list:
        """Run the test on ``groups`` (name -> observations) with ``settings``; returns its rows."""
        return _resolve(self.function)(groups, settings)


@functools.cache
def _resolve(path: str) -> Callable:
    module, _, attribute = path.partition(":")
    return getattr(importlib.import_module(module), attribute)


STAT_TESTS: Registry[StatTest] = Registry("statistical test")

_BUILT_IN = (
    StatTest("mann_whitney", "Mann-Whitney U", "analysis.stats:run_mann_whitney", "two_group", mark="W",
             trial_default=True, participant_default=True),
    StatTest("brunner_munzel", "Brunner-Munzel", "analysis.stats:run_brunner_munzel", "two_group", mark="B",
             trial_default=True),
    StatTest("mood_median", "Mood's median test", "analysis.stats:run_mood_median", "two_group", mark="M",
             trial_default=True),
    StatTest("welch_t", "Welch's t-test", "analysis.stats:run_welch_t", "two_group", mark="t", trial_default=True),
    StatTest("kruskal", "Kruskal-Wallis", "analysis.stats:run_kruskal_wallis", "omnibus", plan_name="kruskal_dunn",
             trial_default=True, participant_default=True),
    StatTest("dunn", "Dunn's test", "analysis.stats:run_dunn", "post_hoc", mark="D", omnibus="kruskal"),
    StatTest("wilcoxon", "Wilcoxon signed-rank", "analysis.participants:run_wilcoxon", "two_group", paired=True,
             participant_default=True),
    StatTest("friedman", "Friedman", "analysis.participants:run_friedman", "omnibus", paired=True,
             plan_name="friedman_conover", participant_default=True, post_hoc_needs_p=True),
    StatTest("conover_friedman", "Conover's test for Friedman", "analysis.participants:run_conover_friedman",
             "post_hoc", paired=True, omnibus="friedman"),
)
for _test in _BUILT_IN:
    STAT_TESTS.add(_test.name, _test)

#: The ``test`` column's values: the registered names.
TestName = Literal[tuple(STAT_TESTS.names())]  # type: ignore[valid-type]


def stat_tests(*, kind: Kind | None = None, paired: bool | None = None) -> list[StatTest]:
    """The registered tests in registration order, optionally only those of ``kind`` / pairing."""
    return [
        test for test in STAT_TESTS.values()
        if (kind is None or test.kind == kind) and (paired is None or test.paired == paired)
    ]


def post_hoc_of(omnibus: StatTest) -> StatTest:
    """The post-hoc test that follows ``omnibus``."""
    return next(test for test in stat_tests(kind="post_hoc") if test.omnibus == omnibus.name)


def plan_names(unit: Unit) -> tuple[str, ...]:
    """What a comparison of ``unit`` may list in ``tests:``; paired tests need unit ``participant``."""
    return tuple(t.plan_name for t in STAT_TESTS.values() if t.plan_name and (unit == "participant" or not t.paired))


def by_plan_name(name: str) -> StatTest:
    """The test a comparison names ``name`` (an omnibus test for "kruskal_dunn")."""
    for test in STAT_TESTS.values():
        if test.plan_name == name:
            return test
    raise UnknownNameError("comparison test", name, [t.plan_name for t in STAT_TESTS.values() if t.plan_name])


def participant_default(*, paired: bool, groups: int) -> StatTest:
    """The per-participant test for a family of ``groups`` groups, paired or not."""
    kind = "two_group" if groups == 2 else "omnibus"
    return next(t for t in stat_tests(kind=kind, paired=paired) if t.participant_default)


#: Test name -> label, and marked test -> mark, in registration order.
TEST_LABELS: dict[str, str] = {test.name: test.label for test in STAT_TESTS.values()}
TEST_MARKS: dict[str, str] = {test.name: test.mark for test in STAT_TESTS.values() if test.mark}
#: Each post-hoc test and the omnibus test of its family that must be significant for it to count.
POST_HOC_OMNIBUS: dict[str, str] = {test.name: test.omnibus for test in stat_tests(kind="post_hoc")}
