"""Creates, finds and destroys live sessions; bounds how many run at once.

One :class:`SessionManager` belongs to one web application (it is started and stopped in the app's
lifespan). Sessions are keyed by a string the caller chooses (the participant's id, or
``demo:<user>`` for an experimenter recording demonstrations). Trial results are delivered on a
small worker pool so that saving them never delays a tick.
"""

from __future__ import annotations

import functools
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from typing import Literal

from server.kernel.errors import ConfigError, TeleopStudyError
from server.live.contract import SessionHandle
from server.live.delivery import delivery_pool
from server.live.session import LiveSession
from server.live.worker import HostPool, SessionProcess
from server.live.trial import TrialResult


class SessionLimitError(TeleopStudyError):
    """Every live-session slot is taken."""


#: How long a caller waits for another's start of the same session, in [s] (a Ray actor may take a while).
START_WAIT_S = 90.0
#: Where a session may run (see :class:`SessionManager`).
ISOLATIONS = ("thread", "process", "ray")


class SessionManager:
    """The application's live sessions.

    Args:
        max_sessions: How many sessions may exist at once (each holds a scene, a thread and a
            viser server). A 2-core machine holds 8 at 100 Hz; see the README's Performance section.
        on_trial_end: Default ``on_trial_end`` for new sessions (called on the worker pool).
        idle_timeout_s: A session with no participant connected and no trial running for this long,
            in [s], is destroyed by :meth:`reap_idle` (and by the reaper thread, once started).
        isolation: ``thread``: sessions run in this process (tests, scripts); ``process``: each in
            a child process of its own (:class:`~server.live.worker.SessionProcess`), which is how
            the web server holds 8 sessions at 100 Hz on two cores; ``ray``: each in a Ray actor on
            any node of the cluster this process joined (:class:`~server.cluster.sessions.RaySession`,
            ``serve --ray``). With ``ray`` the cluster's room bounds the sessions instead of
            ``max_sessions`` (a full cluster raises :class:`SessionLimitError` too), and a session
            another web server created is joined, not created again.
        ray_session: The handle class of a Ray-hosted session (``ray`` isolation; its callers pass
            :class:`~server.cluster.sessions.RaySession` with the deployment's namespace bound),
            called as the other handles are, plus this manager's ``owner`` id.
        sessions_per_process: With ``process`` isolation, how many sessions one child process
            may host (ticked back to back on one thread: :mod:`server.live.ticker`); 1 gives each
            session a process of its own. See :class:`~server.live.worker.HostPool`.
        session_options: Keyword options passed to every :class:`LiveSession`.
    """

    def __init__(
        self,
        *,
        max_sessions: int = 8,
        on_trial_end: Callable[[TrialResult], None] | None = None,
        idle_timeout_s: float = 600.0,
        isolation: Literal["thread", "process", "ray"] = "thread",
        ray_session: Callable[..., SessionHandle] | None = None,
        sessions_per_process: int = 1,
        **session_options,
    ) -> None:
        if isolation not in ISOLATIONS:
            raise ConfigError(f"isolation must be one of {', '.join(ISOLATIONS)}, got {isolation!r}")
        self.isolation = isolation
        if isolation == "ray" and ray_session is None:
            raise ConfigError("ray isolation needs the Ray session handle (ray_session)")
        self.ray_session = ray_session
        self.hosts = HostPool(sessions_per_process) if isolation == "process" else None
        #: This manager's owner id towards Ray-hosted sessions (one per web server).
        self.owner = uuid.uuid4().hex
        self.max_sessions = int(max_sessions)
        self.on_trial_end = on_trial_end
        self.idle_timeout_s = float(idle_timeout_s)
        self.session_options = session_options
        self._sessions: dict[str, SessionHandle] = {}
        self._idle_since: dict[str, float] = {}
        self._lock = threading.Lock()
        #: Keys whose session is being started, and the event set once it has (or failed to).
        self._starting: dict[str, threading.Event] = {}
        self._executor: ThreadPoolExecutor | None = None
        self._reaper: threading.Thread | None = None
        self._stopping = threading.Event()

    # ---------------------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the worker pool and the idle reaper."""
        if self._executor is None:
            self._executor = delivery_pool(2)
        if self._reaper is None:
            self._stopping.clear()
            self._reaper = threading.Thread(target=self._reap_forever, name="live-reaper", daemon=True)
            self._reaper.start()

    def stop(self) -> None:
        """Stop every session (running trials are interrupted and saved), then the worker pool."""
        self._stopping.set()
        with self._lock:
            sessions = list(self._sessions.values())
            self._sessions.clear()
            self._idle_since.clear()
        for session in sessions:
            # A Ray-hosted session another web server also serves carries on there.
            getattr(session, "leave", session.stop)()
        if self.hosts is not None:
            self.hosts.stop()
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        if self._reaper is not None:
            self._reaper.join(2.0)
            self._reaper = None

    # ---------------------------------------------------------------------------------------------

    def get(self, key: str) -> SessionHandle | None:
        with self._lock:
            return self._sessions.get(key)

    def get_or_create(
        self, key: str, *, on_trial_end: Callable[[TrialResult], None] | None = None, **options
    ) -> SessionHandle:
        """The session for ``key``, created and started if needed. A caller that finds the session
        still starting (another request for the same participant created it) waits for its start.

        Raises:
            SessionLimitError: ``max_sessions`` sessions exist already (or the cluster is full).
        """
        while True:
            with self._lock:
                starting = self._starting.get(key)
                if starting is None:
                    session = self._sessions.get(key)
                    if session is not None and session.alive:
                        return session
                    session = self._create(key, on_trial_end=on_trial_end, **options)
                    started = self._starting[key] = threading.Event()
                    break
            starting.wait(START_WAIT_S)
        try:
            session.start()
        except BaseException:
            with self._lock:
                if self._sessions.get(key) is session:
                    self._sessions.pop(key)
            raise
        finally:
            with self._lock:
                self._starting.pop(key, None)
            started.set()
        return session

    def _create(self, key: str, *, on_trial_end: Callable[[TrialResult], None] | None, **options) -> SessionHandle:
        """A new, not yet started session for ``key`` in place of a dead one; the caller holds the lock."""
        if key in self._sessions:  # its thread or process died: replace it
            self._sessions.pop(key)
            self._idle_since.pop(key, None)
        if self.isolation != "ray" and len(self._sessions) >= self.max_sessions:
            raise SessionLimitError(
                f"all {self.max_sessions} live-session slots are in use; try again in a few minutes"
            )
        if self._executor is None:
            self.start()
        merged = {**self.session_options, **options}
        if self.isolation == "ray":
            factory = functools.partial(self.ray_session, owner=self.owner)
        else:
            factory = functools.partial(SessionProcess, hosts=self.hosts) if self.isolation == "process" \
                else LiveSession
            merged.pop("on_lost", None)
        session = factory(key, on_trial_end=on_trial_end or self.on_trial_end, executor=self._executor, **merged)
        self._sessions[key] = session
        return session

    def destroy(self, key: str) -> None:
        """Stop and forget the session for ``key`` (a no-op when there is none)."""
        with self._lock:
            session = self._sessions.pop(key, None)
            self._idle_since.pop(key, None)
        if session is not None:
            session.stop()

    def keys(self) -> list[str]:
        with self._lock:
            return list(self._sessions)

    def sessions(self) -> dict[str, SessionHandle]:
        with self._lock:
            return dict(self._sessions)

    def __len__(self) -> int:
        with self._lock:
            return len(self._sessions)

    # ---------------------------------------------------------------------------------------------

    def reap_idle(self, now: float | None = None) -> list[str]:
        """Destroy sessions idle for longer than ``idle_timeout_s``; returns their keys."""
        now = time.monotonic() if now is None else now
        expired = []
        with self._lock:
            for key, session in self._sessions.items():
                busy = session.connected or session.snapshot().running
                if busy:
                    self._idle_since.pop(key, None)
                    continue
                since = self._idle_since.setdefault(key, now)
                if now - since >= self.idle_timeout_s:
                    expired.append(key)
        for key in expired:
            self.destroy(key)
        return expired

    def _reap_forever(self) -> None:
        while not self._stopping.wait(5.0):
            self.reap_idle()
