"""What the experimenter reads instead of the plan's internal step keys and raw numbers."""

from __future__ import annotations

from server.protocols import get_instrument
from server.kernel.errors import UnknownNameError
from server.protocols.plan import ParticipantPlan, Step
from server.web.rendering import pretty

PAGE_STEPS = {"consent": "Consent", "instructions": "Instructions"}


def describe_step(step: Step | None) -> str:
    """``b1.c2.survey.competence`` → ``Questionnaire: Perceived competence · Pick place ·
    after joint_ms (Interface B)``; None (nothing left) → ``Finished``."""
    if step is None:
        return "Finished"
    if step.kind in PAGE_STEPS:
        return PAGE_STEPS[step.kind]
    condition = f"{step.condition or step.map} ({step.label})" if step.label else (step.condition or step.map)
    if step.kind == "trial":
        parts = [f"{pretty(step.phase)} trial {step.trial_index}", pretty(step.task), condition]
    else:
        where = f"after {condition}" if step.condition else "after the block"
        parts = [f"Questionnaire: {get_instrument(step.instrument).title}", pretty(step.task), where]
    return " · ".join(part for part in parts if part)


def seconds(value: float | None) -> str:
    """A duration for reading: ``7.51`` → ``8 s``, ``75.2`` → ``1 min 15 s``; None → ``–``."""
    if value is None:
        return "–"
    whole = max(0, round(value))
    return f"{whole} s" if whole < 60 else f"{whole // 60} min {whole % 60:02d} s"


def describe_key(plan: ParticipantPlan, key: str | None) -> str:
    """The step ``key`` of ``plan`` in words (``–`` for no key, the key itself if the plan has none)."""
    if key is None:
        return "–"
    try:
        return describe_step(plan.step(key))
    except UnknownNameError:
        return key
