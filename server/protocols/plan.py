"""A participant's plan: the ordered steps a protocol, cohort and slot give them.

The plan is a pure function of the protocol, the cohort, the participant's slot in it and the study
seed (:func:`build_plan`); it is computed once at enrolment and stored with the participant, so a
later protocol version never changes the path of someone already enrolled.

Step keys are neutral (``b1.c2.test.1``: block 1, that participant's second condition, test trial 1)
so that nothing a participant can see names a condition. Keys:

* ``consent``, ``instructions``;
* ``practice.<n>`` for the practice trials;
* ``b<i>.c<j>.training.<n>`` and ``b<i>.c<j>.test.<n>`` for trials, ``i`` and ``j`` from 1 in the
  participant's own block and condition order;
* ``b<i>.c<j>.survey.<instrument>`` after a condition, ``b<i>.survey.<instrument>`` after a block.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

from server.protocols.counterbalance import derived_rng, factor_orders, rows_for_sequence, sequence_count
from server.protocols.instruments import InstrumentName
from server.protocols.schema import Block, CohortDesign, MapChoice, Protocol

StepKind = Literal["consent", "instructions", "trial", "survey"]
TrialPhase = Literal["practice", "training", "test"]


class PlanModel(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Step(PlanModel):
    """One step of a participant's path.

    Attributes:
        key: Neutral, unique key (see the module docstring).
        kind: What the step is.
        block_position: 0 for the practice, 1.. for the blocks in the participant's order.
        block_id: The protocol's block id (``practice`` for the practice).
        task: Registered task name (trials and surveys of a block).
        robot: Registered robot name (trials).
        condition: Real condition name; experimenter-only.
        map: Action map name; experimenter-only.
        checkpoint: Trained weights of the map; experimenter-only.
        config: Config of the map; experimenter-only.
        n_modes: Declared number of modes, if any.
        label: The neutral label participants see.
        phase: ``practice``, ``training`` or ``test`` (trials).
        trial_index: 1-based number of the trial within its phase.
        trial_number: 1-based number of the trial within its condition, training trials first (the
            export's ``trial`` column, so training trial 2 and test trial 2 never share a key).
        time_limit_s: The trial's limit in [s].
        allow_reset: Whether the reset button works in the trial.
        instrument: The questionnaire (surveys).
    """

    key: str
    kind: StepKind
    block_position: int | None = None
    block_id: str | None = None
    task: str | None = None
    robot: str | None = None
    condition: str | None = None
    map: str | None = None
    checkpoint: str | None = None
    config: dict[str, Any] | None = None
    n_modes: int | None = None
    label: str | None = None
    phase: TrialPhase | None = None
    trial_index: int | None = None
    trial_number: int | None = None
    time_limit_s: float | None = None
    allow_reset: bool | None = None
    instrument: InstrumentName | None = None


class BlockPlan(PlanModel):
    """One block as a participant meets it.

    Attributes:
        position: 0 for the practice, then 1.. in the participant's order.
        block_id: Protocol block id, or ``practice``.
        task: Registered task name.
        robot: Registered robot name.
        title: Heading for participants.
        instructions: Text shown before the block.
        conditions: Condition names in this participant's order (one entry for the practice).
        labels: The neutral labels in the same order.
    """

    position: int
    block_id: str
    task: str
    robot: str
    title: str
    instructions: str
    conditions: list[str]
    labels: list[str]


class ParticipantPlan(PlanModel):
    """Everything a participant will do, in order.

    Attributes:
        cohort: Cohort name.
        slot: The participant's 0-based position in the cohort's allocation.
        sequence: ``slot mod sequence_count``: which of the cohort's sequences they follow.
        sequence_count: How many distinct sequences the cohort's design has.
        blocks: The practice (if any) and the blocks, in order.
        steps: Every step, in order.
    """

    cohort: str
    slot: int
    sequence: int
    sequence_count: int
    blocks: list[BlockPlan]
    steps: list[Step]

    def step(self, key: str) -> Step:
        for step in self.steps:
            if step.key == key:
                return step
        from server.kernel.errors import UnknownNameError

        raise UnknownNameError("step", key, [s.key for s in self.steps])


def design_factors(design: CohortDesign, seed: int) -> list[list[tuple[int, ...]]]:
    """The rows of every factor of a cohort: block order first, then each block's condition order."""
    factors = [factor_orders(design.block_order, len(design.blocks), derived_rng(seed, design.name, "blocks"))]
    for block in design.blocks:
        rng = derived_rng(seed, design.name, "conditions", block.id)
        factors.append(factor_orders(block.condition_order, len(block.conditions), rng))
    return factors


def cohort_sequence_count(protocol: Protocol, cohort: str, seed: int) -> int:
    """How many distinct sequences the cohort's design hands out in one cycle."""
    return sequence_count([len(rows) for rows in design_factors(protocol.design(cohort), seed)])


def _choice_fields(choice: MapChoice) -> dict[str, Any]:
    return {
        "map": choice.map,
        "checkpoint": choice.checkpoint,
        "config": dict(choice.config),
        "n_modes": choice.n_modes,
    }


def build_plan(protocol: Protocol, cohort: str, slot: int, seed: int) -> ParticipantPlan:
    """The plan of the participant in ``slot`` of ``cohort``.

    Args:
        protocol: A validated protocol (time limits resolved).
        cohort: Cohort name (``main`` for a protocol without cohorts).
        slot: 0-based allocation slot within the cohort.
        seed: The study seed.
    """
    design = protocol.design(cohort)
    factors = design_factors(design, seed)
    sizes = [len(rows) for rows in factors]
    count = sequence_count(sizes)
    sequence = slot % count
    rows = rows_for_sequence(sequence, sizes)
    block_order = factors[0][rows[0]]

    steps: list[Step] = [Step(key="consent", kind="consent"), Step(key="instructions", kind="instructions")]
    blocks: list[BlockPlan] = []
    if design.practice is not None:
        practice = design.practice
        robot = protocol.robot_of(practice.robot)
        blocks.append(
            BlockPlan(
                position=0, block_id="practice", task=practice.task, robot=robot, title="Practice",
                instructions=practice.instructions, conditions=[practice.map], labels=[practice.label],
            )
        )
        for n in range(1, practice.trials + 1):
            steps.append(
                Step(
                    key=f"practice.{n}", kind="trial", block_position=0, block_id="practice",
                    task=practice.task, robot=robot, condition=practice.map, label=practice.label,
                    phase="practice", trial_index=n, trial_number=n, time_limit_s=practice.time_limit_s,
                    allow_reset=protocol.reset_allowed(practice.allow_reset), **_choice_fields(practice),
                )
            )
    for position, block_index in enumerate(block_order, start=1):
        block = design.blocks[block_index]
        condition_order = factors[1 + block_index][rows[1 + block_index]]
        conditions = [block.conditions[i] for i in condition_order]
        blocks.append(
            BlockPlan(
                position=position, block_id=block.id, task=block.task, robot=protocol.robot_of(block.robot),
                title=block.title or block.task.replace("_", " ").capitalize(),
                instructions=block.instructions,
                conditions=[c.name or c.map for c in conditions],
                labels=[c.label or "" for c in conditions],
            )
        )
        steps.extend(_block_steps(protocol, block, position, conditions, seed, cohort, slot))
    return ParticipantPlan(cohort=cohort, slot=slot, sequence=sequence, sequence_count=count, blocks=blocks, steps=steps)


def _block_steps(
    protocol: Protocol, block: Block, position: int, conditions: list, seed: int, cohort: str, slot: int
) -> list[Step]:
    robot = protocol.robot_of(block.robot)
    allow_reset = protocol.reset_allowed(block.allow_reset)
    steps: list[Step] = []
    surveys = block.surveys

    def survey_steps(prefix: str, condition: Any | None, scope: str) -> list[Step]:
        if surveys is None:
            return []
        instruments = list(surveys.instruments)
        if surveys.order == "random":
            derived_rng(seed, cohort, slot, "surveys", block.id, scope).shuffle(instruments)
        extra = (
            {"condition": condition.name, "map": condition.map, "label": condition.label}
            if condition is not None
            else {}
        )
        return [
            Step(
                key=f"{prefix}.survey.{instrument}", kind="survey", block_position=position,
                block_id=block.id, task=block.task, instrument=instrument, **extra,
            )
            for instrument in instruments
        ]

    for c_position, condition in enumerate(conditions, start=1):
        prefix = f"b{position}.c{c_position}"
        number = 0
        for phase_name, phase in (("training", block.training), ("test", block.test)):
            for n in range(1, phase.trials + 1):
                number += 1
                steps.append(
                    Step(
                        key=f"{prefix}.{phase_name}.{n}", kind="trial", block_position=position,
                        block_id=block.id, task=block.task, robot=robot, condition=condition.name,
                        label=condition.label, phase=phase_name, trial_index=n, trial_number=number,
                        time_limit_s=phase.time_limit_s, allow_reset=allow_reset, **_choice_fields(condition),
                    )
                )
        if surveys is not None and surveys.when == "after_condition":
            steps.extend(survey_steps(prefix, condition, condition.name))
    if surveys is not None and surveys.when == "after_block":
        steps.extend(survey_steps(f"b{position}", None, "block"))
    return steps
