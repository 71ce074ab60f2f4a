"""What a protocol will do before anyone is enrolled: the study builder's plan preview.

For each cohort: the conditions as participants see them (neutral labels) beside the real ones, the
rows of every counterbalancing factor and the sequences they combine into (from
:mod:`server.protocols.plan`, the functions enrolment uses, so the preview is what participants
get), how many participants the target N puts on each sequence, the trials with their time limits,
the surveys and when they come, and an estimate of a participant's time.

The time estimate is an upper bound on the trials (every trial running to its limit) plus fixed
rates for the rest, stated with the figures: :data:`SECONDS_PER_ITEM` per rated survey item,
:data:`SECONDS_PER_PAIR` per NASA-TLX pair choice and :data:`READING_WORDS_PER_MINUTE` for the
consent, instructions and block instructions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from server.protocols.instruments import get_instrument
from server.protocols.plan import ParticipantPlan, build_plan, design_factors
from server.protocols.schema import CohortDesign, Protocol

#: Sequences listed per cohort; a design with more (random permutations of many conditions) is cut.
MAX_SEQUENCES_SHOWN = 48
SECONDS_PER_ITEM = 10.0
SECONDS_PER_PAIR = 5.0
READING_WORDS_PER_MINUTE = 200.0


@dataclass(frozen=True)
class ConditionView:
    """A condition: what participants see (``label``) and what it is."""

    label: str
    name: str
    map: str
    checkpoint: str | None
    n_modes: int | None


@dataclass(frozen=True)
class BlockView:
    """One block of a cohort: its conditions, order scheme and rows, trials and surveys.

    Attributes:
        order_rows: The condition-order factor's rows as labels, in the order slots use them (the
            first :data:`MAX_SEQUENCES_SHOWN`; ``order_row_count`` says how many there are).
        training_trials, test_trials: Trials per condition.
        training_limit_s, test_limit_s: Each trial's limit in [s].
        surveys: Instrument names; ``surveys_when`` and ``surveys_order`` as in the protocol.
    """

    id: str
    task: str
    robot: str
    conditions: list[ConditionView]
    order_scheme: str
    order_rows: list[list[str]]
    order_row_count: int
    training_trials: int
    training_limit_s: float | None
    test_trials: int
    test_limit_s: float | None
    surveys: list[str]
    surveys_when: str | None
    surveys_order: str | None


@dataclass(frozen=True)
class SequenceView:
    """One sequence: the blocks in order, each with its condition labels in order."""

    sequence: int
    blocks: list[tuple[str, list[str]]]


@dataclass(frozen=True)
class Balance:
    """How the target N falls on the sequences: balanced when it is a multiple of their count.

    Attributes:
        sequences: Distinct sequences in one allocation cycle.
        factor_rows: Rows of each factor (block order first, then each block's condition order).
        target_n: The cohort's planned participants, if set.
        per_sequence: Participants every sequence gets at the target N (the floor).
        left_over: Sequences that get one more (0 when balanced).
        balanced_n: The smallest balanced N at or above the target (the sequence count without one).
    """

    sequences: int
    factor_rows: list[int]
    target_n: int | None
    per_sequence: int | None
    left_over: int | None
    balanced_n: int

    @property
    def balanced(self) -> bool | None:
        return None if self.target_n is None else self.left_over == 0


@dataclass(frozen=True)
class Duration:
    """A participant's estimated time in [s], by part (see the module docstring)."""

    trials_s: float
    trials: int
    surveys_s: float
    survey_items: int
    survey_pairs: int
    reading_s: float
    words: int

    @property
    def total_s(self) -> float:
        return self.trials_s + self.surveys_s + self.reading_s


@dataclass(frozen=True)
class CohortView:
    name: str
    site: str | None
    practice: ConditionView | None
    practice_trials: int
    practice_limit_s: float | None
    block_order_scheme: str
    block_order_rows: list[list[str]]
    block_order_row_count: int
    blocks: list[BlockView]
    sequences: list[SequenceView]
    balance: Balance
    duration: Duration


@dataclass(frozen=True)
class PlanPreview:
    seed: int
    cohorts: list[CohortView]


def preview(protocol: Protocol, seed: int) -> PlanPreview:
    """The plan preview of a validated protocol with the study seed ``seed``."""
    return PlanPreview(seed, [_cohort(protocol, design, seed) for design in protocol.designs()])


def _cohort(protocol: Protocol, design: CohortDesign, seed: int) -> CohortView:
    factors = design_factors(design, seed)
    sizes = [len(rows) for rows in factors]
    count = math.prod(sizes)
    plans = [build_plan(protocol, design.name, slot, seed) for slot in range(min(count, MAX_SEQUENCES_SHOWN))]
    practice = design.practice
    return CohortView(
        name=design.name,
        site=design.site,
        practice=(ConditionView(practice.label, practice.map, practice.map, practice.checkpoint, practice.n_modes)
                  if practice is not None else None),
        practice_trials=practice.trials if practice is not None else 0,
        practice_limit_s=practice.time_limit_s if practice is not None else None,
        block_order_scheme=design.block_order.scheme,
        block_order_rows=[[design.blocks[i].id for i in row] for row in factors[0][:MAX_SEQUENCES_SHOWN]],
        block_order_row_count=len(factors[0]),
        blocks=[_block(protocol, block, factors[1 + index]) for index, block in enumerate(design.blocks)],
        sequences=[SequenceView(p.sequence, [(b.block_id, b.labels) for b in p.blocks if b.position > 0]) for p in plans],
        balance=_balance(sizes, design.target_n),
        duration=_duration(protocol, design, plans[0]),
    )


def _block(protocol: Protocol, block, rows: list[tuple[int, ...]]) -> BlockView:
    conditions = [ConditionView(c.label or "", c.name or c.map, c.map, c.checkpoint, c.n_modes) for c in block.conditions]
    surveys = block.surveys
    return BlockView(
        id=block.id, task=block.task, robot=protocol.robot_of(block.robot), conditions=conditions,
        order_scheme=block.condition_order.scheme,
        order_rows=[[conditions[i].label for i in row] for row in rows[:MAX_SEQUENCES_SHOWN]],
        order_row_count=len(rows),
        training_trials=block.training.trials, training_limit_s=block.training.time_limit_s,
        test_trials=block.test.trials, test_limit_s=block.test.time_limit_s,
        surveys=list(surveys.instruments) if surveys else [],
        surveys_when=surveys.when if surveys else None, surveys_order=surveys.order if surveys else None,
    )


def _balance(sizes: list[int], target_n: int | None) -> Balance:
    count = math.prod(sizes)
    if target_n is None:
        return Balance(count, sizes, None, None, None, count)
    return Balance(count, sizes, target_n, target_n // count, target_n % count, math.ceil(target_n / count) * count)


def _duration(protocol: Protocol, design: CohortDesign, plan: ParticipantPlan) -> Duration:
    trials = [step for step in plan.steps if step.kind == "trial"]
    instruments = [get_instrument(step.instrument) for step in plan.steps if step.kind == "survey"]
    items = sum(len(instrument.items) for instrument in instruments)
    pairs = sum(len(instrument.pairs) for instrument in instruments)
    texts = [protocol.consent, protocol.instructions, *(b.instructions for b in design.blocks)]
    if design.practice is not None:
        texts.append(design.practice.instructions)
    words = sum(len(text.split()) for text in texts)
    return Duration(
        trials_s=sum(step.time_limit_s or 0.0 for step in trials), trials=len(trials),
        surveys_s=items * SECONDS_PER_ITEM + pairs * SECONDS_PER_PAIR, survey_items=items, survey_pairs=pairs,
        reading_s=words / READING_WORDS_PER_MINUTE * 60.0, words=words,
    )
