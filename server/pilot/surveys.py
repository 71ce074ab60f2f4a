"""How a simulated participant answers surveys: synthesized from its own trial outcomes.

The rule, for the survey after a condition (or after a block, over the whole block):

1. Its *performance* ``p`` in [0, 1] over the trials it just ran with that condition is
   ``0.6 × success rate + 0.4 × (1 − mean duration / time limit)``.
2. Every rated item where a higher score is better (the instrument's ``high_is_good``: competence,
   Likert) answers ``minimum + p × (maximum − minimum)``; NASA-TLX subscales, where a higher score is worse
   (more workload, or for ``performance`` more failure), answer ``maximum − p × (maximum − minimum)``.
3. Seeded Gaussian noise with a standard deviation of a tenth of the scale is added, and the answer
   is rounded to the instrument's step and clipped to its range.
4. In a weighted NASA-TLX pair, the subscale with the higher rating is chosen (the first on a tie).

Exports mark every answer of a simulated participant (``simulated`` column), so these never mix
with people's answers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from server.protocols.instruments import Instrument, get_instrument, pair_item_name

SUCCESS_WEIGHT = 0.6
NOISE_FRACTION = 0.1


@dataclass(frozen=True)
class TrialSummary:
    """What the synthesis rule needs of one trial."""

    condition: str | None
    success: bool
    duration_s: float
    time_limit_s: float


def performance(trials: Sequence[TrialSummary]) -> float:
    """The participant's performance in [0, 1] over ``trials`` (0.5 when there are none)."""
    if not trials:
        return 0.5
    success = float(np.mean([t.success for t in trials]))
    speed = float(np.mean([1.0 - min(1.0, t.duration_s / t.time_limit_s) for t in trials]))
    return SUCCESS_WEIGHT * success + (1.0 - SUCCESS_WEIGHT) * speed


def synthesize_answers(
    instrument: Instrument, trials: Sequence[TrialSummary], rng: np.random.Generator
) -> dict[str, float]:
    """Every answer of ``instrument`` (rated items and, if weighted, the pairs) by the rule above."""
    p = performance(trials)
    span = instrument.maximum - instrument.minimum
    workload = not instrument.high_is_good
    answers: dict[str, float] = {}
    for item in instrument.items:
        centre = instrument.maximum - p * span if workload else instrument.minimum + p * span
        value = centre + rng.normal(0.0, NOISE_FRACTION * span)
        steps = round((value - instrument.minimum) / instrument.step)
        answers[item.name] = float(
            np.clip(instrument.minimum + steps * instrument.step, instrument.minimum, instrument.maximum)
        )
    for first, second in instrument.pairs:
        answers[pair_item_name(first, second)] = 1.0 if answers[second] > answers[first] else 0.0
    return answers


def answer_survey_step(step, block_trials: Sequence[TrialSummary], rng: np.random.Generator) -> dict[str, float]:
    """The answers to a survey ``step`` of a participant's plan, from the trials of its block:
    those with the step's condition, or all of them for a survey after the whole block."""
    relevant = [t for t in block_trials if step.condition in (None, t.condition)]
    return synthesize_answers(get_instrument(step.instrument), relevant, rng)
