"""What the web server keeps about live participants: their session, visit, running trial and socket.

One :class:`WebRuntime` lives in ``app.state.web`` for the app's lifetime (see
:func:`server.web.web_lifespan`). It binds each participant who is on a trial page to a live session
(:class:`~server.live.contract.SessionHandle`) of the shared
:class:`~server.live.manager.SessionManager` and stores every trial that session finishes through
:mod:`server.services.participation`. It also holds the experimenters' demonstration runs.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocket

from server.core.config import Settings
from server.live.contract import SessionHandle
from server.live.manager import SessionManager
from server.live.recording import DemoRecorder
from server.live.trial import TickChunk, TrialResult
from server.web.issued_links import IssuedLinks
from server.services import participation, runs
from server.services.enrolment import plan_of
from server.storage.tables import Participant

log = logging.getLogger(__name__)


#: How long the release of a finished participant's session waits for the "saved" confirmation, in [s].
RELEASE_WAIT_S = 10.0


def participant_session_key(participant_id: int) -> str:
    return f"participant:{participant_id}"


@dataclass
class ParticipantBinding:
    """A participant's live state on this server.

    Attributes:
        participant_id: Database id.
        session: Their live session.
        visit_id: The open ``sessions`` row (one per connected browser visit).
        trial_id: The ``trials`` row of the attempt that runs now, if one does.
        socket: The input websocket in charge (a newer one replaces it).
        lock: Serialises loading and starting.
    """

    participant_id: int
    session: SessionHandle
    visit_id: int | None = None
    trial_id: int | None = None
    socket: WebSocket | None = None
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)


class WebRuntime:
    """The app's live participants and their storage glue.

    Args:
        settings: Server settings (checkpoint directory, public URL).
        session_factory: Database sessions.
        manager: The app's live-session manager.
    """

    def __init__(self, settings: Settings, session_factory: Callable[[], Session], manager: SessionManager) -> None:
        self.settings = settings
        self.session_factory = session_factory
        self.manager = manager
        self.bindings: dict[int, ParticipantBinding] = {}
        #: Each experimenter's demonstration run, by username.
        self.demos: dict[str, DemoRecorder] = {}
        #: Participant links just issued in the dashboard (shown again on reload, never stored).
        self.issued_links = IssuedLinks()
        #: Each live session's binding, for its loss report (the binding may have left
        #: :attr:`bindings` by then: a dead session's binding is dropped on the next look-up).
        self._binding_of: weakref.WeakKeyDictionary[SessionHandle, ParticipantBinding] = weakref.WeakKeyDictionary()
        #: With sessions that outlive a web server (Ray-hosted ones): whether a participant's
        #: session runs anywhere, by participant id (set by :func:`server.web.web_lifespan`).
        self.session_runs_anywhere: Callable[[int], bool] | None = None

    # ---------------------------------------------------------------------------------------------

    def binding(self, participant_id: int) -> ParticipantBinding | None:
        binding = self.bindings.get(participant_id)
        if binding is not None and (
            self.manager.get(participant_session_key(participant_id)) is not binding.session
            or not binding.session.alive
        ):
            # The manager reaped or replaced the session: forget it.
            self.bindings.pop(participant_id, None)
            return None
        return binding

    async def ensure_session(self, participant: Participant) -> ParticipantBinding:
        """The participant's binding with their next trial step loaded (created if needed).

        A session that already shows this step, ready to start, is reused; otherwise the step is
        (re)loaded with the seed of its next attempt.
        """
        binding = self.binding(participant.id)
        if binding is None:
            options = {"on_lost": self._on_lost} if self.manager.isolation == "ray" else {}
            session = await run_in_threadpool(
                self.manager.get_or_create,
                participant_session_key(participant.id),
                on_trial_end=self._store_callback(participant.id),
                on_ticks=self._ticks_callback(participant.id),
                observe=bool(participant.simulated),  # the observation a simulated participant acts on
                **options,
            )
            binding = self.bindings.get(participant.id)
            if binding is None or binding.session is not session:
                binding = self.bindings[participant.id] = ParticipantBinding(participant.id, session)
                self._binding_of[session] = binding
                if session.snapshot().state == "running":
                    # A session another web server ran (or this one before a restart): its running
                    # attempt is the participant's running trial row.
                    binding.trial_id = await run_in_threadpool(self._running_trial_id, participant.id)
        async with binding.lock:
            view, attempt = await run_in_threadpool(self._view_and_attempt, participant.id)
            step = view.step
            if step is None or step.kind != "trial":
                raise LookupError("the participant's next step is not a trial")
            snapshot = binding.session.snapshot()
            reusable = (
                binding.session.spec is not None
                and binding.session.spec.key == step.key
                and snapshot.state in ("ready", "running")
                and snapshot.last_end is None
            )
            if not reusable:
                spec = participation.trial_spec(view, attempt=attempt, checkpoint_dir=self.settings.checkpoint_dir)
                await run_in_threadpool(binding.session.load, spec)
        return binding

    def _view_and_attempt(self, participant_id: int) -> tuple[participation.ParticipantView, int]:
        with self.session_factory() as db:
            participant = db.get(Participant, participant_id)
            view = participation.participant_view(db, participant)
            step = view.step
            attempt = runs.next_attempt(db, participant, step.key) if step is not None else 1
            # Touch the relationships the spec needs while the session is open.
            _ = participant.study.seed
            return view, attempt

    # ---------------------------------------------------------------------------------------------

    async def begin_trial(self, binding: ParticipantBinding) -> None:
        """Record a new attempt at the loaded step, then start it (only while connected)."""
        async with binding.lock:
            session = binding.session
            snapshot = session.snapshot()
            if snapshot.state != "ready" or not session.connected or session.spec is None:
                return
            spec = session.spec
            n_modes = snapshot.n_modes

            key = participation.new_idempotency_key()  # one for every try: a retry begins the same attempt
            began: list[int] = []

            def begin() -> None:
                with self.session_factory() as db:
                    participant = db.get(Participant, binding.participant_id)
                    trial = runs.begin_trial(
                        db, participant, spec.key, idempotency_key=key,
                        visit_id=binding.visit_id, n_modes=n_modes, control_rate_hz=session.rate_hz,
                    )
                    began.append(trial.id)

            # A database busy with the other sessions' ticks (SQLite's one writer) is waited for.
            await run_in_threadpool(participation.until_saved, begin)
            trial_id = began[-1]
            binding.trial_id = trial_id
            try:
                session.start_trial()
            except Exception:
                binding.trial_id = None
                await run_in_threadpool(self._interrupt, trial_id, "start_failed")
                raise

    def _running_trial_id(self, participant_id: int) -> int | None:
        with self.session_factory() as db:
            trial = runs.running_trial(db, participant_id)
            return None if trial is None else trial.id

    def _on_lost(self, session: SessionHandle) -> None:
        """A session that reports its own loss (a Ray-hosted one) did: flag its running attempt."""
        binding = self._binding_of.get(session)
        if binding is not None:
            self.session_lost(binding)

    def session_lost(self, binding: ParticipantBinding) -> None:
        """``binding``'s session died (its process crashed, or its cluster node was lost): its running
        attempt is stored as interrupted with the ticks stored so far (``end_reason`` the session's
        ``lost_reason``: ``node_lost`` for a Ray node, else ``session_lost``). The participant's next
        load starts a new session."""
        trial_id, binding.trial_id = binding.trial_id, None
        if trial_id is None:
            return
        reason = getattr(binding.session, "lost_reason", "session_lost")
        participation.until_saved(lambda: self._interrupt(trial_id, reason))
        log.warning("participant %s: live session lost mid-trial (%s); attempt %s interrupted",
                    binding.participant_id, reason, trial_id)

    def sweep_orphaned(self) -> list[int]:
        """Flag the running attempts whose session runs nowhere any more (see
        :func:`runs.interrupt_orphaned`); only with :attr:`session_runs_anywhere`. Returns their ids."""
        if self.session_runs_anywhere is None:
            return []

        def runs_anywhere(participant_id: int) -> bool:
            binding = self.bindings.get(participant_id)
            return (binding is not None and binding.session.alive) or self.session_runs_anywhere(participant_id)

        with self.session_factory() as db:
            flagged = runs.interrupt_orphaned(db, runs_anywhere)
        if flagged:
            log.warning("attempts whose live session runs nowhere any more, now interrupted: %s", flagged)
        return flagged

    def _interrupt(self, trial_id: int, reason: str) -> None:
        """Flag the running attempt ``trial_id`` interrupted for ``reason`` (its last stored tick
        as its duration)."""
        with self.session_factory() as db:
            runs.interrupt_lost(db, trial_id, reason=reason)

    def _store_callback(self, participant_id: int) -> Callable[[TrialResult], None]:
        def store(result: TrialResult) -> None:
            binding = self.bindings.get(participant_id)
            trial_id = binding.trial_id if binding is not None else None
            if trial_id is None:
                return  # a trial that was never recorded as started (cannot happen via the web)
            if binding is not None:
                binding.trial_id = None
            participation.store_result_until_saved(self.session_factory, trial_id, result)
            if binding is not None and not result.interrupted and not self._trials_left(participant_id):
                # The last trial is stored: free the slot once the participant's page says "saved".
                threading.Thread(
                    target=self._release_when_saved, args=(binding, result.number),
                    name=f"release-{participant_id}", daemon=True,
                ).start()

        return store

    def _ticks_callback(self, participant_id: int) -> Callable[[TickChunk], None]:
        def store(chunk: TickChunk) -> None:
            binding = self.bindings.get(participant_id)
            trial_id = binding.trial_id if binding is not None else None
            if trial_id is not None:
                participation.store_ticks_until_saved(self.session_factory, trial_id, chunk)

        return store

    def _trials_left(self, participant_id: int) -> bool:
        with self.session_factory() as db:
            participant = db.get(Participant, participant_id)
            done = set(runs.progress(db, participant).done)
            return any(step.kind == "trial" and step.key not in done for step in plan_of(participant).steps)

    def _release_when_saved(self, binding: ParticipantBinding, number: int) -> None:
        """Destroy ``binding``'s session once its snapshot shows result ``number`` saved (the session
        confirms delivery after ``on_trial_end`` returns), or after :data:`RELEASE_WAIT_S` at most."""
        deadline = time.monotonic() + RELEASE_WAIT_S
        while time.monotonic() < deadline:
            end = binding.session.snapshot().last_end
            if end is not None and end.number == number and (end.saved or end.error):
                break
            time.sleep(0.02)
        self.release(binding.participant_id, binding.session)

    def release(self, participant_id: int, session: SessionHandle | None = None) -> None:
        """Free a participant's live-session slot (only ``session``'s, when given). A browser still
        on the trial page keeps the last state it was sent; its input goes nowhere."""
        key = participant_session_key(participant_id)
        current = self.manager.get(key)
        if current is None or (session is not None and current is not session):
            return
        self.manager.destroy(key)
        binding = self.bindings.get(participant_id)
        if binding is not None and binding.session is current:
            self.bindings.pop(participant_id, None)
        log.info("freed the live-session slot of participant %s", participant_id)

    # ---------------------------------------------------------------------------------------------

    def open_visit(self, participant_id: int, *, carried_on: int | None = None) -> int:
        """A new visit; ``carried_on`` is a running attempt that goes on in it (see :func:`runs.open_visit`)."""
        with self.session_factory() as db:
            participant = db.get(Participant, participant_id)
            return runs.open_visit(db, participant, carried_on=carried_on).id

    def close_visit(self, visit_id: int) -> None:
        with self.session_factory() as db:
            runs.close_visit(db, visit_id, reason="disconnected")
