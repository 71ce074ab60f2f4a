"""The participant's own routes, reached through their link token (``/api/participant/{token}``).

A token resolves to exactly one participant; an unknown token is 404 everywhere, and nothing here
returns a condition name, map, checkpoint or another participant's data.
"""

from __future__ import annotations

from fastapi import APIRouter, status
from sqlalchemy.orm import Session

from server.api.deps import ParticipantDep, SessionDep
from server.api.schemas import (
    BlockPublic,
    ParticipantProgress,
    StepComplete,
    StepPublic,
    StepReceipt,
    SurveyForm,
    SurveyItemPublic,
    SurveyReceipt,
    SurveySubmit,
)
from server.protocols import get_instrument
from server.protocols.instruments import pair_item_name
from server.services import runs, studies
from server.services.enrolment import plan_of
from server.services.errors import NotFoundError
from server.storage.tables import Participant, ProtocolVersion

router = APIRouter(prefix="/api/participant/{token}", tags=["participant"])


def _view(db: Session, participant: Participant) -> ParticipantProgress:
    plan = plan_of(participant)
    state = runs.progress(db, participant)
    done = set(state.done)
    version = db.get(ProtocolVersion, participant.protocol_version_id)
    protocol = studies.version_protocol(version)
    return ParticipantProgress(
        study_title=protocol.title,
        status=participant.status,
        consent=protocol.consent,
        instructions=protocol.instructions,
        blocks=[
            BlockPublic(position=b.position, title=b.title, task=b.task, instructions=b.instructions, labels=b.labels)
            for b in plan.blocks
        ],
        steps=[
            StepPublic(
                key=s.key, kind=s.kind, block_position=s.block_position, task=s.task, label=s.label,
                phase=s.phase, trial_index=s.trial_index, time_limit_s=s.time_limit_s,
                allow_reset=s.allow_reset, instrument=s.instrument, done=s.key in done,
            )
            for s in plan.steps
        ],
        next_step=state.next_step.key if state.next_step else None,
        steps_done=len(state.done),
        steps_total=state.total,
        completion_url=protocol.completion_url if state.completed else None,
    )


@router.get("", response_model=ParticipantProgress)
def get_view(participant: ParticipantDep, db: SessionDep) -> ParticipantProgress:
    """The participant's steps, texts and progress (the web pages render this)."""
    runs.touch(db, participant)
    return _view(db, participant)


@router.post("/steps/{step_key}/complete", response_model=StepReceipt)
def complete_step(step_key: str, body: StepComplete, participant: ParticipantDep, db: SessionDep) -> StepReceipt:
    """Finish the consent or instructions page (must be the next step; repeats are harmless)."""
    completion = runs.complete_step(db, participant, step_key, idempotency_key=body.idempotency_key)
    state = runs.progress(db, participant)
    return StepReceipt(
        step_key=completion.step_key, completed_at=completion.completed_at,
        next_step=state.next_step.key if state.next_step else None,
    )


@router.get("/surveys/{step_key}", response_model=SurveyForm)
def get_survey(step_key: str, participant: ParticipantDep) -> SurveyForm:
    """The questionnaire of a survey step: items, anchors and scale."""
    step = next((s for s in plan_of(participant).steps if s.key == step_key and s.kind == "survey"), None)
    if step is None or step.instrument is None:
        raise NotFoundError(f"no survey step {step_key!r}")
    instrument = get_instrument(step.instrument)
    return SurveyForm(
        step_key=step.key, instrument=instrument.name, title=instrument.title, label=step.label,
        minimum=instrument.minimum, maximum=instrument.maximum, step=instrument.step,
        items=[SurveyItemPublic(name=i.name, text=i.text, low=i.low, high=i.high) for i in instrument.items],
        pairs=list(instrument.pairs), pair_items=[pair_item_name(a, b) for a, b in instrument.pairs],
    )


@router.post("/surveys/{step_key}", response_model=SurveyReceipt, status_code=status.HTTP_200_OK)
def submit_survey(step_key: str, body: SurveySubmit, participant: ParticipantDep, db: SessionDep) -> SurveyReceipt:
    """Submit every answer of a survey step. The answers are committed before this returns."""
    submission, duplicate = runs.submit_survey(
        db, participant, step_key, body.answers, idempotency_key=body.idempotency_key
    )
    state = runs.progress(db, participant)
    return SurveyReceipt(
        step_key=submission.step_key, submission_id=submission.id, duplicate=duplicate,
        next_step=state.next_step.key if state.next_step else None,
    )
