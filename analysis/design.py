"""The comparisons a study was designed for: the ``analysis:`` block of a protocol file.

A study's per-(task, cohort) tables compare the conditions of one block. The questions a study asks
often pool across blocks and cohorts: the thesis's §4.2.2 compares DPC with one mode against three
modes over the Barrier task (all three Kinova cohorts) and the Shelf task (one cohort), §4.2.3 DPC
against PCA over Shelf and Pour. A protocol declares such comparisons once::

    analysis:
      comparisons:
        - name: q1_modes
          title: "Q1: DPC with 1 vs 3 modes, Barrier & Shelf"
          reference: "§4.2.2, Fig. 4.11"
          include:
            - {task: barrier}                                # every cohort that runs it
            - {task: shelf, cohorts: [kinova_dpc_vs_1mode]}
          groups:
            one_mode: [dpc_1mode]                            # group -> condition names
            three_modes: [dpc]
          metrics: [duration_s, success, competence.score]
          tests: [mann_whitney]
          unit: trial

``teleop-study analyze`` runs each comparison beside the per-(task, cohort) tables
(:mod:`analysis.comparisons`) and names each output after it. The protocol file travels with the
export (``protocol_v<N>.yaml``), so the analyst needs the export folder only.

This module holds the file format and the checks that need no study: which metric names and tests
exist. Whether a comparison's tasks, cohorts and conditions exist is checked against the protocol
(:meth:`AnalysisPlan.check_against`, called by the protocol's validation).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, field_validator, model_validator

from analysis.errors import AnalysisError
from analysis.stat_tests import Unit, plan_names
from server.kernel.errors import validation_problems

Identifier = Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]{0,62}$")]

#: Per-trial metrics (``trials.csv`` columns and what the analysis derives from them).
TRIAL_METRICS: tuple[str, ...] = (
    "success", "duration_s", "mode_switches", "resets_voluntary", "resets_involuntary", "resets_total",
    "joystick_smoothness", "robot_smoothness", "joystick_ldlj", "robot_ldlj", "joystick_sparc", "robot_sparc",
)
_TRIAL_PATTERNS = (re.compile(r"^mode_\d+_time_s$"), re.compile(r"^outcome\.(\*|[a-z0-9_]+)$"))

#: Tests a comparison may name, by unit: the registered tests' plan names
#: (:attr:`analysis.stat_tests.StatTest.plan_name`). ``kruskal_dunn`` is Kruskal-Wallis then Dunn's
#: test on every pair; ``friedman_conover`` is Friedman then Conover's test (paired designs only).
TRIAL_TESTS: tuple[str, ...] = plan_names("trial")
PARTICIPANT_TESTS: tuple[str, ...] = plan_names("participant")
ComparisonTest = Literal[PARTICIPANT_TESTS]  # type: ignore[valid-type]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Selection(_Strict):
    """Which data of a task a comparison takes."""

    task: str = Field(description="A task that a block of the protocol runs.")
    cohorts: list[Identifier] | None = Field(
        default=None, min_length=1,
        description="The cohorts whose data is taken; every cohort that runs the task when omitted.",
    )


class Comparison(_Strict):
    """One comparison a study was designed for."""

    name: Identifier = Field(
        description="A lower-case identifier; the outputs are named after it (comparisons/<name>...)."
    )
    title: Annotated[str, StringConstraints(min_length=1, max_length=200)] = Field(description="A heading for the report.")
    reference: Annotated[str, StringConstraints(max_length=500)] = Field(
        default="", description="Where it comes from (a thesis section and figure)."
    )
    include: list[Selection] = Field(
        min_length=1, max_length=50, description="The tasks (and cohorts) pooled into the comparison."
    )
    groups: dict[Identifier, list[Identifier]] = Field(
        description=(
            "Group name -> the condition names (a condition's name) pooled into the group; at least two "
            "groups, and a condition belongs to one group at most."
        )
    )
    metrics: list[Annotated[str, StringConstraints(min_length=1, max_length=100)]] = Field(
        min_length=1, max_length=100,
        description=(
            "Metric names: a per-trial metric (success, duration_s in [s], mode_switches, mode_<k>_time_s "
            "in [s], outcome.<category>, ...), a survey metric (competence.score, likert.control, "
            "nasa_tlx.weighted, ...), or every metric of an instrument (likert.*)."
        ),
    )
    tests: list[ComparisonTest] | None = Field(
        default=None, min_length=1,
        description="The tests to run; by default the unit's defaults (analysis.comparisons.default_tests).",
    )
    unit: Unit = Field(
        default="trial",
        description=(
            "trial: every trial (and every survey answer) is an observation; participant: each "
            "participant's mean per group, tested paired when every participant has every group."
        ),
    )

    @field_validator("groups")
    @classmethod
    def _groups(cls, groups: dict[str, list[str]]) -> dict[str, list[str]]:
        if len(groups) < 2:
            raise ValueError(f"a comparison needs at least two groups, got {list(groups)}")
        seen: dict[str, str] = {}
        for group, conditions in groups.items():
            if not conditions:
                raise ValueError(f"group {group!r} names no condition")
            for condition in conditions:
                if condition in seen:
                    raise ValueError(f"condition {condition!r} is in groups {seen[condition]!r} and {group!r}; a condition belongs to one group")
                seen[condition] = group
        return groups

    @field_validator("metrics")
    @classmethod
    def _metrics(cls, metrics: list[str]) -> list[str]:
        unknown = [m for m in metrics if not _is_metric_name(m)]
        if unknown:
            raise ValueError(
                f"unknown metric(s) {', '.join(repr(m) for m in unknown)}; per-trial metrics are "
                f"{', '.join(TRIAL_METRICS)}, mode_<k>_time_s and outcome.<category>; survey metrics are "
                "<instrument>.<item> (competence.score, likert.control, nasa_tlx.weighted, likert.*)"
            )
        if len(set(metrics)) != len(metrics):
            raise ValueError(f"metrics are listed twice: {metrics}")
        return metrics

    @model_validator(mode="after")
    def _tests_fit_unit(self) -> Comparison:
        allowed = TRIAL_TESTS if self.unit == "trial" else PARTICIPANT_TESTS
        wrong = [t for t in self.tests or () if t not in allowed]
        if wrong:
            raise ValueError(f"test(s) {', '.join(wrong)} need unit: participant (paired values); unit {self.unit!r} allows {', '.join(allowed)}")
        return self

    def condition_groups(self) -> dict[str, str]:
        """Condition name -> group name."""
        return {condition: group for group, conditions in self.groups.items() for condition in conditions}

    def survey_instruments(self) -> set[str]:
        """The instrument export names its survey metrics refer to."""
        return {m.split(".", 1)[0] for m in self.metrics if not is_trial_metric(m)}


class AnalysisPlan(_Strict):
    """The ``analysis:`` block of a protocol."""

    comparisons: list[Comparison] = Field(
        default_factory=list, max_length=100, description="The comparisons, each with a unique name."
    )

    @field_validator("comparisons")
    @classmethod
    def _unique(cls, comparisons: list[Comparison]) -> list[Comparison]:
        names = [c.name for c in comparisons]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ValueError(f"comparison names must be unique; {', '.join(repeated)} repeat")
        return comparisons

    def check_against(self, runs: Mapping[str, Mapping[str, tuple[set[str], set[str]]]]) -> None:
        """Refuse a comparison that names a task, cohort, condition or survey that the study lacks.

        Args:
            runs: Cohort -> task -> (condition names, instrument export names surveyed), as the
                protocol's blocks define them.

        Raises:
            ValueError: Naming the comparison and what it refers to.
        """
        for comparison in self.comparisons:
            where = f"analysis comparison {comparison.name!r}"
            selected: list[tuple[str, str]] = []
            for selection in comparison.include:
                cohorts_with_task = sorted(c for c, tasks in runs.items() if selection.task in tasks)
                if not cohorts_with_task:
                    known = sorted({t for tasks in runs.values() for t in tasks})
                    raise ValueError(f"{where}: no block runs task {selection.task!r}; the protocol's tasks: {', '.join(known)}")
                for cohort in selection.cohorts or ():
                    if cohort not in runs:
                        raise ValueError(f"{where}: unknown cohort {cohort!r}; cohorts: {', '.join(sorted(runs))}")
                    if selection.task not in runs[cohort]:
                        raise ValueError(f"{where}: cohort {cohort!r} does not run task {selection.task!r}; cohorts that do: {', '.join(cohorts_with_task)}")
                selected += [(c, selection.task) for c in (selection.cohorts or cohorts_with_task)]
            conditions = set().union(*(runs[c][t][0] for c, t in selected))
            missing = sorted(set(comparison.condition_groups()) - conditions)
            if missing:
                raise ValueError(
                    f"{where}: condition(s) {', '.join(repr(m) for m in missing)} do not run in the included "
                    f"tasks; their conditions: {', '.join(sorted(conditions))}"
                )
            for group, names in comparison.groups.items():
                if not any(name in runs[c][t][0] for c, t in selected for name in names):
                    raise ValueError(f"{where}: group {group!r} has no data in the included tasks")
            surveyed = set().union(*(runs[c][t][1] for c, t in selected))
            unsurveyed = sorted(comparison.survey_instruments() - surveyed)
            if unsurveyed:
                raise ValueError(
                    f"{where}: metric(s) of {', '.join(unsurveyed)} are not surveyed in the included tasks "
                    f"(surveyed: {', '.join(sorted(surveyed)) or 'none'})"
                )


def is_trial_metric(metric: str) -> bool:
    return metric in TRIAL_METRICS or any(p.match(metric) for p in _TRIAL_PATTERNS)


def _is_metric_name(metric: str) -> bool:
    return is_trial_metric(metric) or re.fullmatch(r"[a-z][a-z0-9_]*\.(\*|[a-z][a-z0-9_]*)", metric) is not None


def metric_matches(pattern: str, metric: str) -> bool:
    """Whether ``metric`` is ``pattern``, or one of the metrics ``<instrument>.*`` stands for."""
    if pattern.endswith(".*"):
        return metric.startswith(pattern[:-1])
    return metric == pattern


def survey_metric_problems(metrics: Iterable[str], items: Mapping[str, Iterable[str]]) -> list[str]:
    """The survey metrics among ``metrics`` that name no item or composite of their instrument.

    Args:
        items: Instrument export name -> the names of its items and composites.
    """
    problems = []
    for metric in metrics:
        if is_trial_metric(metric):
            continue
        instrument, item = metric.split(".", 1)
        if instrument not in items:
            problems.append(f"{metric!r}: no instrument exports as {instrument!r} (known: {', '.join(sorted(items))})")
        elif item != "*" and item not in items[instrument]:
            problems.append(f"{metric!r}: {instrument} has no item {item!r} (items: {', '.join(sorted(items[instrument]))})")
    return problems


def parse_plan(data: object, *, source: str = "analysis block") -> AnalysisPlan:
    """An :class:`AnalysisPlan` from the ``analysis:`` mapping of a protocol file.

    Raises:
        AnalysisError: Naming each problem.
    """
    try:
        return AnalysisPlan.model_validate(data)
    except ValidationError as exc:
        raise AnalysisError(f"{source} is invalid: {validation_problems(exc)}") from None
