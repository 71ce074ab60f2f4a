"""A participant's run through their plan: visits, steps, trials, events, tick logs and surveys.

Every function commits before it returns, so whatever it acknowledges survives a crash of the
server (``kill -9``) and, with SQLite's ``synchronous=FULL``, of the machine. Every submission is
idempotent: trials, surveys and step completions carry a client-chosen idempotency key, events and
tick batches a per-trial sequence number; repeating a request returns the stored row and adds
nothing.

Order is enforced: a step can be started or completed only when it is the participant's next
unfinished step. A finished trial cannot be redone. A trial still ``running`` when the participant
opens a new visit (a crash, a closed tab) is marked ``interrupted``: it stays in the database,
flagged, and the step is repeated as a new attempt.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.protocols import ParticipantPlan, Step, get_instrument
from server.services._tx import committing
from server.services.enrolment import plan_of
from server.services.errors import ConflictError, NotFoundError, StepOrderError
from server.storage.tables import (
    END_REASONS,
    EVENT_KINDS,
    Block,
    Event,
    Participant,
    Visit,
    StepCompletion,
    SurveyResponse,
    SurveySubmission,
    TickBatch,
    Trial,
    utcnow,
)
from server.storage.ticks import ENCODING, encode_batch

IDEMPOTENCY_KEY = re.compile(r"^[A-Za-z0-9_.:-]{8,56}$")
MAX_EVENTS_PER_CALL = 1000


@dataclass(frozen=True)
class Progress:
    """Where a participant is.

    Attributes:
        done: Keys of the finished steps, in plan order.
        total: Number of steps in the plan.
        next_step: The first unfinished step, or None when everything is done.
        running_trial: The trial attempt in progress, if any.
    """

    done: list[str]
    total: int
    next_step: Step | None
    running_trial: Trial | None

    @property
    def completed(self) -> bool:
        return self.next_step is None


@dataclass(frozen=True)
class EventRecord:
    """One event of a trial, as the control loop reports it.

    Attributes:
        seq: 0-based sequence number within the trial (the idempotency key of the event).
        t: Trial time in [s].
        kind: One of ``trial_start``, ``trial_end``, ``mode_switch``, ``reset_voluntary``,
            ``reset_involuntary``, ``subtask``.
        detail: The new mode, the end reason, the reset reason or the subtask name.
    """

    seq: int
    t: float
    kind: str
    detail: str | None = None


def _check_key(key: str) -> str:
    if not isinstance(key, str) or not IDEMPOTENCY_KEY.match(key):
        raise ConflictError("idempotency keys are 8-56 characters of letters, digits and _ . : -")
    return key


def _lock_participant(db: Session, participant_id: int) -> Participant:
    participant = db.execute(
        select(Participant).where(Participant.id == participant_id).with_for_update().execution_options(populate_existing=True)
    ).scalar_one_or_none()
    if participant is None:
        raise NotFoundError(f"no participant with id {participant_id}")
    if participant.status == "withdrawn":
        raise ConflictError(f"participant {participant.code} has withdrawn")
    return participant


def _done_keys(db: Session, participant_id: int) -> set[str]:
    return set(db.scalars(select(StepCompletion.step_key).where(StepCompletion.participant_id == participant_id)))


def _next_step(plan: ParticipantPlan, done: set[str]) -> Step | None:
    for step in plan.steps:
        if step.key not in done:
            return step
    return None


def progress(db: Session, participant: Participant) -> Progress:
    """The participant's finished steps, next step and running trial."""
    plan = plan_of(participant)
    done = _done_keys(db, participant.id)
    running = db.scalar(
        select(Trial).where(Trial.participant_id == participant.id, Trial.status == "running").order_by(Trial.id.desc()).limit(1)
    )
    return Progress(
        done=[s.key for s in plan.steps if s.key in done],
        total=len(plan.steps),
        next_step=_next_step(plan, done),
        running_trial=running,
    )


def _require_next(plan: ParticipantPlan, done: set[str], step_key: str) -> Step:
    step = plan.step(step_key) if step_key in {s.key for s in plan.steps} else None
    if step is None:
        raise NotFoundError(f"no step {step_key!r} in this participant's plan")
    if step_key in done:
        raise StepOrderError(f"step {step_key!r} is already finished")
    expected = _next_step(plan, done)
    if expected is None or expected.key != step_key:
        raise StepOrderError(f"step {step_key!r} is not next; the next step is {expected.key if expected else None!r}")
    return step


def _finish_step(db: Session, participant: Participant, plan: ParticipantPlan, step_key: str, idempotency_key: str) -> None:
    db.add(StepCompletion(participant_id=participant.id, step_key=step_key, idempotency_key=idempotency_key))
    db.flush()
    now = utcnow()
    if participant.started_at is None:
        participant.started_at = now
    if participant.status == "enrolled":
        participant.status = "active"
    done = _done_keys(db, participant.id)
    if _next_step(plan, done) is None:
        participant.status = "completed"
        participant.completed_at = now
    participant.last_seen_at = now


def _replayed(db: Session, table: type, participant: Participant, key: str, step_key: str):
    """The row of ``table`` that an earlier request with idempotency ``key`` stored, or None.

    Raises:
        ConflictError: The key was used for another participant or step.
    """
    existing = db.scalar(select(table).where(table.idempotency_key == key))
    if existing is not None and (existing.participant_id != participant.id or existing.step_key != step_key):
        raise ConflictError("idempotency key already used for another request")
    return existing


class _Claim(NamedTuple):
    """A request for a participant's step, its participant locked: either the row an earlier request
    with the same idempotency key stored (``replay``), or the plan and the step it may now run."""

    participant: Participant
    replay: Any
    plan: ParticipantPlan | None
    step: Step | None


def _claim_step(
    db: Session, participant_id: int, table: type, key: str, step_key: str, *, kinds: tuple[str, ...], wrong_kind: str
) -> _Claim:
    """Lock the participant and look for ``table``'s row stored under ``key``; without one, the
    participant's next step, which must be ``step_key`` and of one of ``kinds``.

    Raises:
        StepOrderError: The step is not next, or of another kind (``wrong_kind`` ends the message).
    """
    participant = _lock_participant(db, participant_id)
    existing = _replayed(db, table, participant, key, step_key)
    if existing is not None:
        return _Claim(participant, existing, None, None)
    plan = plan_of(participant)
    step = _require_next(plan, _done_keys(db, participant.id), step_key)
    if step.kind not in kinds:
        raise StepOrderError(f"step {step_key!r} is a {step.kind}{wrong_kind}")
    return _Claim(participant, None, plan, step)


def complete_step(db: Session, participant: Participant, step_key: str, *, idempotency_key: str) -> StepCompletion:
    """Finish a page step (``consent``, ``instructions``). Trials and surveys finish through
    :func:`end_trial` and :func:`submit_survey`."""
    stored_key = f"page:{_check_key(idempotency_key)}"
    with committing(db):
        claim = _claim_step(
            db, participant.id, StepCompletion, stored_key, step_key,
            kinds=("consent", "instructions"), wrong_kind="; it finishes by its own request",
        )
        if claim.replay is not None:
            return claim.replay
        _finish_step(db, claim.participant, claim.plan, step_key, stored_key)
        completion = db.scalar(select(StepCompletion).where(StepCompletion.idempotency_key == stored_key))
    return completion


def open_visit(db: Session, participant: Participant, *, carried_on: int | None = None) -> Visit:
    """Start a participant's visit. Earlier open visits end (``superseded``) and any trial still
    running is marked ``interrupted``, so its step will be repeated; except ``carried_on``, the id
    of an attempt whose live session runs on into this visit (its web server died and the
    participant reconnected to another, see :mod:`server.cluster.sessions`)."""
    with committing(db):
        participant = _lock_participant(db, participant.id)
        now = utcnow()
        for old in db.scalars(
            select(Visit).where(
                Visit.participant_id == participant.id, Visit.ended_at.is_(None)
            )
        ):
            old.ended_at = now
            old.end_reason = "superseded"
        for trial in db.scalars(select(Trial).where(Trial.participant_id == participant.id, Trial.status == "running")):
            if trial.id != carried_on:
                _flag_interrupted(db, trial, "reconnected", now)
        visit = Visit(participant_id=participant.id)
        db.add(visit)
        participant.last_seen_at = now
        db.flush()
    return visit


def close_visit(db: Session, visit_id: int, *, reason: str = "closed") -> None:
    """End a visit (the browser disconnected). Running trials stay running until the next visit
    or an explicit :func:`interrupt_trial`."""
    with committing(db):
        visit = db.get(Visit, visit_id)
        if visit is None:
            raise NotFoundError(f"no visit {visit_id}")
        if visit.ended_at is None:
            visit.ended_at = utcnow()
            visit.end_reason = reason[:32]


def begin_trial(
    db: Session,
    participant: Participant,
    step_key: str,
    *,
    idempotency_key: str,
    visit_id: int | None = None,
    n_modes: int | None = None,
    control_rate_hz: float = 100.0,
) -> Trial:
    """Start an attempt at the participant's next step, which must be a trial.

    Args:
        step_key: The step (from the plan).
        idempotency_key: Repeating a call with the same key returns the same trial.
        visit_id: The visit the trial runs in.
        n_modes: Modes the map offers (for per-mode times); defaults to the step's declared count.
        control_rate_hz: The loop's tick rate in [Hz].
    """
    _check_key(idempotency_key)
    if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
        raise ConflictError(f"control_rate_hz must be positive and finite, got {control_rate_hz!r}")
    with committing(db):
        claim = _claim_step(db, participant.id, Trial, idempotency_key, step_key, kinds=("trial",), wrong_kind=", not a trial")
        if claim.replay is not None:
            return claim.replay
        participant, step = claim.participant, claim.step
        now = utcnow()
        for running in db.scalars(select(Trial).where(Trial.participant_id == participant.id, Trial.status == "running")):
            running.status = "interrupted"
            running.ended_at = now
        attempt = (
            db.scalar(select(func.max(Trial.attempt)).where(Trial.participant_id == participant.id, Trial.step_key == step_key))
            or 0
        ) + 1
        block = db.scalar(select(Block).where(Block.participant_id == participant.id, Block.position == step.block_position))
        if block is None:  # pragma: no cover - enrolment writes every block of the plan
            raise NotFoundError(f"participant {participant.code} has no block {step.block_position}")
        trial = Trial(
            participant_id=participant.id, block_id=block.id, visit_id=visit_id, step_key=step_key,
            attempt=attempt, idempotency_key=idempotency_key, task=step.task, robot=step.robot,
            condition=step.condition, map=step.map, label=step.label, phase=step.phase,
            trial_number=step.trial_number, time_limit_s=step.time_limit_s,
            n_modes=n_modes if n_modes is not None else step.n_modes, control_rate_hz=control_rate_hz,
            status="running",
        )
        db.add(trial)
        participant.last_seen_at = now
        db.flush()
    return trial


def _lock_trial(db: Session, trial_id: int) -> Trial:
    trial = db.execute(select(Trial).where(Trial.id == trial_id).with_for_update().execution_options(populate_existing=True)).scalar_one_or_none()
    if trial is None:
        raise NotFoundError(f"no trial {trial_id}")
    return trial


def _insert_events(db: Session, trial: Trial, events: Sequence[EventRecord]) -> int:
    if len(events) > MAX_EVENTS_PER_CALL:
        raise ConflictError(f"at most {MAX_EVENTS_PER_CALL} events per call, got {len(events)}")
    for event in events:
        if event.kind not in EVENT_KINDS:
            raise ConflictError(f"unknown event kind {event.kind!r}; kinds: {', '.join(EVENT_KINDS)}")
        if not (isinstance(event.seq, int) and event.seq >= 0):
            raise ConflictError(f"event seq must be a non-negative integer, got {event.seq!r}")
        if not math.isfinite(event.t):
            raise ConflictError(f"event time must be finite, got {event.t!r}")
        if event.detail is not None and len(event.detail) > 200:
            raise ConflictError("event detail is at most 200 characters")
    seqs = [event.seq for event in events]
    existing = set(db.scalars(select(Event.seq).where(Event.trial_id == trial.id, Event.seq.in_(seqs)))) if seqs else set()
    added = 0
    for event in events:
        if event.seq in existing:
            continue
        db.add(Event(trial_id=trial.id, seq=event.seq, t=float(event.t), kind=event.kind, detail=event.detail))
        existing.add(event.seq)
        added += 1
    return added


def record_events(db: Session, trial: Trial, events: Sequence[EventRecord]) -> int:
    """Store events of a running trial; already stored sequence numbers are skipped. Returns the
    number of new rows."""
    with committing(db):
        trial = _lock_trial(db, trial.id)
        if trial.status != "running":
            raise ConflictError(f"trial {trial.id} is {trial.status}; events go to running trials")
        added = _insert_events(db, trial, events)
    return added


def append_ticks(db: Session, trial: Trial, seq: int, columns: Mapping[str, np.ndarray]) -> bool:
    """Store one batch of tick records (see :mod:`server.storage.ticks`). Returns False when batch
    ``seq`` was already stored (a retry)."""
    if not (isinstance(seq, int) and seq >= 0):
        raise ConflictError(f"tick batch seq must be a non-negative integer, got {seq!r}")
    blob, names, n = encode_batch(columns)
    t = np.asarray(columns["t"], dtype=float)
    with committing(db):
        trial = _lock_trial(db, trial.id)
        if trial.status == "interrupted":
            raise ConflictError(f"trial {trial.id} was interrupted; it takes no more ticks")
        if db.scalar(select(TickBatch.id).where(TickBatch.trial_id == trial.id, TickBatch.seq == seq)) is not None:
            return False
        db.add(
            TickBatch(
                trial_id=trial.id, seq=seq, t_start=float(t.min()), t_end=float(t.max()), n_ticks=n,
                columns=names, encoding=ENCODING, data=blob,
            )
        )
    return True


def end_trial(
    db: Session,
    trial: Trial,
    *,
    end_reason: str,
    duration_s: float,
    outcome: str,
    success: bool | None = None,
    metrics: Mapping[str, Any] | None = None,
    events: Sequence[EventRecord] = (),
    timing: Mapping[str, Any] | None = None,
) -> Trial:
    """Finish a running trial, which finishes its step. Repeating the call returns the trial.

    Args:
        end_reason: ``success``, ``timeout``, ``participant`` or ``aborted`` (by the experimenter).
        duration_s: Trial time in [s].
        outcome: The task's outcome (``complete``, ``partial``, ``failed``, ...).
        success: Whether the task was completed; defaults to ``end_reason == "success"``.
        metrics: Task-specific numbers to keep with the trial.
        events: Last events to store in the same transaction (such as ``trial_end``).
        timing: A live trial's pacing record (ticks, missed deadlines, real-time factor, latency).
    """
    if end_reason not in END_REASONS:
        raise ConflictError(f"unknown end reason {end_reason!r}; reasons: {', '.join(END_REASONS)}")
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise ConflictError(f"duration_s must be finite and non-negative, got {duration_s!r}")
    if not outcome or len(outcome) > 32:
        raise ConflictError("outcome must be 1-32 characters")
    with committing(db):
        participant = _lock_participant(db, trial.participant_id)
        trial = _lock_trial(db, trial.id)
        if trial.status == "completed":
            return trial
        if trial.status != "running":
            raise StepOrderError(f"trial {trial.id} was {trial.status}; start the step again")
        _insert_events(db, trial, events)
        trial.status = "completed"
        trial.end_reason = end_reason
        trial.success = bool(success) if success is not None else end_reason == "success"
        trial.outcome = outcome
        trial.duration_s = float(duration_s)
        trial.metrics = dict(metrics) if metrics else None
        trial.timing = dict(timing) if timing else None
        trial.ended_at = utcnow()
        _finish_step(db, participant, plan_of(participant), trial.step_key, f"trial:{trial.id}")
    return trial


def interrupt_trial(
    db: Session,
    trial: Trial,
    *,
    reason: str | None = None,
    duration_s: float | None = None,
    timing: Mapping[str, Any] | None = None,
) -> Trial:
    """Flag a running trial as interrupted, with why (its ``end_reason``: ``disconnect``,
    ``input_lost``, ``experimenter``, ``server_stop``, ``start_failed``, ...) and its trial time
    when it stopped (without ``duration_s``: the trial time of its last stored tick)."""
    if reason is not None and not (isinstance(reason, str) and 1 <= len(reason) <= 16):
        raise ConflictError(f"an interruption's reason must be 1-16 characters, got {reason!r}")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s >= 0):
        raise ConflictError(f"duration_s must be finite and non-negative, got {duration_s!r}")
    return _interrupt_running(db, trial.id, reason, duration_s=duration_s, timing=timing)


def _interrupt_running(db: Session, trial_id: int, reason: str | None, *, duration_s: float | None = None,
                       timing: Mapping[str, Any] | None = None) -> Trial:
    """Flag trial ``trial_id`` as interrupted if it still runs (see :func:`_flag_interrupted`), in
    its own transaction; a no-op for an attempt that has ended."""
    with committing(db):
        trial = _lock_trial(db, trial_id)
        if trial.status == "running":
            _flag_interrupted(db, trial, reason, utcnow(), duration_s=duration_s)
            if timing:
                trial.timing = dict(timing)
    return trial


def _flag_interrupted(db: Session, trial: Trial, reason: str | None, now,  # noqa: ANN001 (a datetime)
                      duration_s: float | None = None) -> None:
    """Flag a running attempt as interrupted, with ``duration_s`` as its duration or, without it
    (its session is gone), the trial time of its last stored tick."""
    if duration_s is None:
        last_tick = db.scalar(select(func.max(TickBatch.t_end)).where(TickBatch.trial_id == trial.id))
        duration_s = float(last_tick or 0.0)
    trial.status = "interrupted"
    trial.end_reason = reason
    trial.duration_s = float(duration_s)
    trial.ended_at = now


def _still_running(db: Session, still_running: Callable[[int], bool] | None) -> set[int]:
    """The participants with a running attempt or an open visit whose live session
    ``still_running`` says runs (asked outside any transaction: each answer may take a round trip
    to a cluster)."""
    if still_running is None:
        return set()
    with committing(db):
        participants = set(db.scalars(select(Trial.participant_id).where(Trial.status == "running")))
        participants |= set(db.scalars(select(Visit.participant_id).where(Visit.ended_at.is_(None))))
    return {participant_id for participant_id in participants if still_running(participant_id)}


def interrupt_abandoned(db: Session, *, still_running: Callable[[int], bool] | None = None) -> list[Trial]:
    """At server start: flag every attempt still ``running`` (its server stopped without ending it,
    by a crash or a kill) as interrupted, with the trial time of its last stored tick as its
    duration, and end the visits left open. Returns the flagged attempts.

    Args:
        still_running: For sessions that outlive a web server (Ray-hosted ones): given a
            participant id, whether that participant's live session still runs somewhere; their
            attempts and visits are left alone. Without it, no live session of this database may
            be running."""
    keep = _still_running(db, still_running)
    with committing(db):
        now = utcnow()
        running = list(db.scalars(select(Trial).where(Trial.status == "running").order_by(Trial.id)))
        flagged = [trial for trial in running if trial.participant_id not in keep]
        for trial in flagged:
            _flag_interrupted(db, trial, "server_stop", now)
        for visit in db.scalars(select(Visit).where(Visit.ended_at.is_(None))):
            if visit.participant_id in keep:
                continue
            visit.ended_at = now
            visit.end_reason = "server_stop"
    return flagged


def interrupt_orphaned(db: Session, still_running: Callable[[int], bool], *, reason: str = "session_lost") -> list[int]:
    """While serving with sessions that outlive a web server: flag the running attempts whose
    participant's live session no longer runs anywhere (its web server died and the participant
    did not come back before the session stopped) as interrupted, with the trial time of their last
    stored tick. Returns the flagged attempts' ids."""
    running = dict(db.execute(select(Trial.id, Trial.participant_id).where(Trial.status == "running")).all())
    db.rollback()  # no transaction stays open while the cluster answers
    gone = [trial_id for trial_id, participant_id in running.items() if not still_running(participant_id)]
    flagged = []
    with committing(db):
        now = utcnow()
        for trial_id in gone:
            trial = _lock_trial(db, trial_id)
            if trial.status == "running":
                _flag_interrupted(db, trial, reason, now)
                flagged.append(trial_id)
    return flagged


def interrupt_lost(db: Session, trial_id: int, *, reason: str = "node_lost") -> Trial:
    """Flag a running attempt that its live session cannot go on with (its node died, its process
    crashed, it could not start the trial) as interrupted for ``reason``, with the trial time of
    its last stored tick as its duration; what was stored stays. A no-op for an attempt that has
    ended."""
    return _interrupt_running(db, trial_id, reason)


def running_trial(db: Session, participant_id: int) -> Trial | None:
    """The participant's attempt that is running now, if one is (there is at most one)."""
    return db.scalar(select(Trial).where(Trial.participant_id == participant_id, Trial.status == "running")
                     .order_by(Trial.id.desc()).limit(1))


def trial_by_id(db: Session, trial_id: int) -> Trial:
    """The trial row ``trial_id``; raises ``LookupError`` when there is none."""
    trial = db.get(Trial, trial_id)
    if trial is None:
        raise LookupError(f"no trial {trial_id}")
    return trial


def next_attempt(db: Session, participant: Participant, step_key: str) -> int:
    """The attempt number the next begin of ``step_key`` will get (1 for the first)."""
    top = db.scalar(
        select(func.max(Trial.attempt)).where(Trial.participant_id == participant.id, Trial.step_key == step_key)
    )
    return int(top or 0) + 1


def completed_trial(db: Session, participant_id: int, step_key: str) -> Trial | None:
    """The completed attempt at a trial step, or None."""
    return db.scalar(select(Trial).where(
        Trial.participant_id == participant_id, Trial.step_key == step_key, Trial.status == "completed"
    ))


def submit_survey(
    db: Session, participant: Participant, step_key: str, answers: Mapping[str, float], *, idempotency_key: str
) -> tuple[SurveySubmission, bool]:
    """Store every answer of a survey step (all items required). Returns the submission and whether
    it was a repeat of an earlier request (then nothing new is stored)."""
    _check_key(idempotency_key)
    with committing(db):
        claim = _claim_step(
            db, participant.id, SurveySubmission, idempotency_key, step_key, kinds=("survey",), wrong_kind=", not a survey"
        )
        if claim.replay is not None:
            return claim.replay, True
        participant, plan, step = claim.participant, claim.plan, claim.step
        if step.instrument is None:
            raise StepOrderError(f"step {step_key!r} is a {step.kind}, not a survey")
        clean = get_instrument(step.instrument).validate_answers(dict(answers))
        block = db.scalar(select(Block).where(Block.participant_id == participant.id, Block.position == step.block_position))
        submission = SurveySubmission(
            participant_id=participant.id, block_id=block.id if block else None, step_key=step_key,
            idempotency_key=idempotency_key, instrument=step.instrument, task=step.task, condition=step.condition,
        )
        db.add(submission)
        db.flush()
        for item, score in clean.items():
            db.add(SurveyResponse(submission_id=submission.id, item=item, score=score))
        _finish_step(db, participant, plan, step_key, f"survey:{submission.id}")
    return submission, False


def touch(db: Session, participant: Participant) -> None:
    """Record that the participant's link was used just now."""
    with committing(db):
        row = db.get(Participant, participant.id)
        if row is not None:
            row.last_seen_at = utcnow()
