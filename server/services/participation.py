"""A participant's path through their plan: the use cases the participant pages and both pilots share.

:mod:`server.services.runs` owns the order of steps, idempotency and durability; this module adds
what a participant's client (the web pages, the headless pilot, the realtime pilot) needs on top:
their next step with its neutral headings (:class:`ParticipantView`), the
:class:`~server.live.trial.TrialSpec` of a trial step with its reproducible seed, the number of the
next attempt, and storing a finished live trial (its tick log in batches, its events, then its end
or its interruption).

Nothing here reveals a condition: the view carries only neutral labels; the real map name goes
into the ``TrialSpec``, which stays on the server.
"""

from __future__ import annotations

import hashlib
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from server.live.trial import TickChunk, TrialResult, TrialSpec
from server.protocols import ParticipantPlan, Protocol, Step, from_snapshot, resolve_checkpoint
from server.protocols.plan import BlockPlan
from server.services import runs
from server.services.enrolment import participant_by_token, plan_of
from server.storage.tables import Participant

#: Ticks per stored batch (the storage accepts up to 10 000).
TICK_BATCH = 2000


def new_idempotency_key() -> str:
    """A fresh key for one form or request (128 random bits, URL-safe)."""
    return secrets.token_urlsafe(16)


def resolve_participant(db: Session, token: str) -> Participant:
    """The participant a link token belongs to; raises ``NotFoundError`` for anything else."""
    return participant_by_token(db, token)


@dataclass
class ParticipantView:
    """What a participant page needs to know.

    Attributes:
        participant: The participant row.
        protocol: Their protocol version.
        plan: Their plan.
        progress: Finished steps and the next one.
    """

    participant: Participant
    protocol: Protocol
    plan: ParticipantPlan
    progress: runs.Progress

    @property
    def step(self) -> Step | None:
        return self.progress.next_step

    @property
    def step_number(self) -> int:
        """1-based position of the next step in the plan (total + 1 when done)."""
        return len(self.progress.done) + 1

    @property
    def total(self) -> int:
        return self.progress.total

    def block(self) -> BlockPlan | None:
        step = self.step
        if step is None or step.block_position is None:
            return None
        for block in self.plan.blocks:
            if block.position == step.block_position:
                return block
        return None

    def first_of_block(self) -> bool:
        """Whether the next step is the first trial of its block (show the block's instructions)."""
        step = self.step
        if step is None or step.kind != "trial":
            return False
        earlier = [s for s in self.plan.steps if s.block_position == step.block_position and s.kind == "trial"]
        return bool(earlier) and earlier[0].key == step.key

    def trial_heading(self) -> str:
        """Neutral heading of a trial step: "Practice · trial 1 of 2", "Interface A · trial 2 of 3"."""
        step = self.step
        if step is None or step.kind != "trial":
            return ""
        same = [
            s for s in self.plan.steps
            if s.kind == "trial" and s.block_position == step.block_position and s.label == step.label
        ]
        index = next(i for i, s in enumerate(same, start=1) if s.key == step.key)
        label = step.label or "Trial"
        return f"{label} · trial {index} of {len(same)}"


def participant_view(db: Session, participant: Participant) -> ParticipantView:
    protocol = from_snapshot(participant.protocol_version.protocol)
    return ParticipantView(participant, protocol, plan_of(participant), runs.progress(db, participant))


def trial_seed(study_seed: int, participant_id: int, step_key: str, attempt: int) -> int:
    """A reproducible scene seed for one attempt at one trial step, in [0, 2**31)."""
    digest = hashlib.sha256(f"{study_seed}:{participant_id}:{step_key}:{attempt}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def trial_spec(view: ParticipantView, *, attempt: int, checkpoint_dir: Path) -> TrialSpec:
    """The live-session spec of the participant's next step, which must be a trial."""
    step = view.step
    if step is None or step.kind != "trial":
        raise ValueError("the participant's next step is not a trial")
    checkpoint = (
        str(resolve_checkpoint(step.checkpoint, checkpoint_dir)) if step.checkpoint is not None else None
    )
    return TrialSpec(
        key=step.key,
        task=step.task or "",
        robot=step.robot,
        map=step.map or "",
        config=dict(step.config or {}),
        checkpoint=checkpoint,
        time_limit_s=step.time_limit_s,
        allow_reset=bool(step.allow_reset) if step.allow_reset is not None else True,
        label=step.label or "",
        seed=trial_seed(view.participant.study.seed, view.participant.id, step.key, attempt),
    )


#: Tries at storing a trial result, and the wait before the first retry in [s] (doubling, at most
#: :data:`STORE_MAX_WAIT_S`): together about a minute in which the database may be locked or away.
STORE_ATTEMPTS = 9
STORE_FIRST_WAIT_S = 0.25
STORE_MAX_WAIT_S = 15.0


def until_saved(
    store: Callable[[], None],
    *,
    attempts: int = STORE_ATTEMPTS,
    first_wait_s: float = STORE_FIRST_WAIT_S,
    sleep: Callable[[float], None] = time.sleep,
) -> None:
    """Call ``store`` (an idempotent write) again while the database is locked or unreachable
    (``OperationalError``), up to ``attempts`` times with doubling waits. The last failure is
    raised: for a trial result the participant's HUD then says that saving failed."""
    for attempt in range(1, attempts + 1):
        try:
            store()
            return
        except OperationalError:
            if attempt == attempts:
                raise
            sleep(min(first_wait_s * 2 ** (attempt - 1), STORE_MAX_WAIT_S))


def store_result_until_saved(session_factory: Callable[[], Session], trial_id: int, result: TrialResult, **retry) -> None:
    """:func:`store_result` with retries (see :func:`until_saved` for ``retry``); each try is
    idempotent, so what an earlier try stored is not stored twice."""
    until_saved(lambda: store_result(session_factory, trial_id, result), **retry)


def store_ticks_until_saved(session_factory: Callable[[], Session], trial_id: int, chunk: TickChunk) -> None:
    """Store one chunk of a running trial's ticks as tick batch ``chunk.seq``, with retries; a
    chunk for an attempt that is no longer running (a newer visit flagged it) is dropped."""

    def store() -> None:
        with session_factory() as db:
            trial = runs.trial_by_id(db, trial_id)
            if trial.status == "running":
                runs.append_ticks(db, trial, chunk.seq, {name: np.asarray(v) for name, v in chunk.ticks.items()})

    until_saved(store)


def store_result(session_factory: Callable[[], Session], trial_id: int, result: TrialResult) -> None:
    """Store a live trial: tick batches, events, then its end (or its interruption).

    Every call is idempotent (batches and events carry sequence numbers), so a retry after a
    failure stores nothing twice. An attempt that a newer visit has already flagged as interrupted
    is left as it is.
    """
    events = [
        runs.EventRecord(seq=i, t=float(e["t"]), kind=e["kind"], detail=(e.get("detail") or None))
        for i, e in enumerate(result.events)
    ]
    with session_factory() as db:
        trial = runs.trial_by_id(db, trial_id)
        if trial.status == "interrupted":
            return  # a newer visit already flagged it (the browser reconnected first)
        ticks = result.ticks
        n = len(ticks.get("t", ()))
        for seq, start in enumerate(range(0, n, TICK_BATCH), start=result.first_tick_batch):
            batch = {name: np.asarray(values[start : start + TICK_BATCH]) for name, values in ticks.items()}
            runs.append_ticks(db, trial, seq, batch)
        if result.interrupted:
            runs.record_events(db, trial, events)
            runs.interrupt_trial(db, trial, reason=result.interruption, duration_s=result.duration_s,
                                 timing=result.timing)
            return
        runs.end_trial(
            db,
            trial,
            end_reason=result.end_reason,
            duration_s=result.duration_s,
            outcome=result.outcome or ("complete" if result.success else "failed"),
            success=result.success,
            metrics={k: float(v) for k, v in result.metrics.items()} or None,
            events=events,
            timing=result.timing,
        )
