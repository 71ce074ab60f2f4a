"""The one interface of a live session, wherever it runs.

:class:`SessionHandle` is everything the web layer (:mod:`server.web`), the session manager and the
benchmarks call on a session. Three implementations exist: :class:`~server.live.session.LiveSession`
(in this process, one simulation thread), :class:`~server.live.worker.SessionProcess` (a handle on
a ``LiveSession`` in a child process) and :class:`~server.cluster.sessions.RaySession` (a handle on
a ``LiveSession`` in a Ray actor on any node of a cluster). ``tests/test_live_contract.py`` checks
every implementation against it.

Lifecycle: :meth:`~SessionHandle.start`, then :meth:`~SessionHandle.load` a :class:`TrialSpec`,
:meth:`~SessionHandle.connect` when the participant's input opens, :meth:`~SessionHandle.start_trial`
(the web's input pump presses the start button through it), and each finished trial reaches the
``on_trial_end`` callback the session was built with as a :class:`TrialResult`.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from server.control.loop import Command
from server.live.input import InputSample
from server.live.pacing import TimingStats
from server.live.snapshot import SessionSnapshot
from server.live.streaming import StreamStats
from server.live.trial import Interruption, SceneInfo, TrialSpec


@runtime_checkable
class SessionInput(Protocol):
    """A session's input channel as the web server sees it (the watchdog and latching live behind it)."""

    def submit(self, command: Command, *, received_at: float | None = None) -> None:
        """Record a validated command; ``received_at`` is its ``time.monotonic()`` arrival, in [s]."""
        ...

    def sample(self, now: float | None = None) -> InputSample:
        """The latest input, its age and whether the watchdog has fired."""
        ...

    @property
    def watchdog_trips(self) -> int: ...

    @property
    def messages(self) -> int: ...


@runtime_checkable
class SessionHandle(Protocol):
    """A live session: a scene, its control loop, a viewer and the participant's input.

    Attributes:
        session_id: The manager's key.
        rate_hz: Tick rate in [Hz].
        input: Where the participant's input goes.
        viewer_port: The loopback port of the session's viser server on this machine, None before
            the first load (and always for a session on another node: :meth:`serve_viewer`
            reaches its viewer).

    Every method raises :class:`~server.live.trial.LiveSessionError` when the session cannot do
    what is asked in its current state.
    """

    session_id: str
    rate_hz: float
    viewer_port: int | None

    @property
    def input(self) -> SessionInput: ...

    # ---- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Start the simulation (and the viewer)."""
        ...

    def stop(self, timeout_s: float = ...) -> None:
        """Interrupt a running trial (still delivered), then stop."""
        ...

    @property
    def alive(self) -> bool: ...

    def load(self, spec: TrialSpec) -> None:
        """Put ``spec``'s scene and map in place (a running trial is interrupted first)."""
        ...

    def unload(self) -> None: ...

    @property
    def spec(self) -> TrialSpec | None:
        """The loaded trial's spec (the real condition: never shown to the participant)."""
        ...

    def scene_info(self) -> SceneInfo | None: ...

    # ---- presence ----------------------------------------------------------------------------

    def connect(self) -> None:
        """A participant input connection opened."""
        ...

    def claim_input(self) -> bool:
        """The connection that opened last takes over the input: a trial still running under an
        earlier connection is interrupted (kept, flagged, repeated). True if one was. A trial
        whose earlier connection was on a web server that has gone runs on."""
        ...

    def disconnect(self) -> None:
        """A participant input connection closed; with none left a running trial is interrupted."""
        ...

    @property
    def connected(self) -> bool: ...

    # ---- trial control -----------------------------------------------------------------------

    def start_trial(self) -> None:
        """Begin the loaded trial (only while connected, and not once it has ended)."""
        ...

    def end_trial(self) -> None:
        """End the running trial at the participant's request."""
        ...

    def abort_trial(self) -> None:
        """End the running trial as ``aborted`` by the experimenter."""
        ...

    def reset_episode(self) -> None: ...

    def interrupt_trial(self, why: Interruption) -> bool:
        """End a running trial as interrupted (kept, flagged, repeated); True if one ran."""
        ...

    # ---- what the HUD, the dashboard and the benchmarks read ---------------------------------

    def snapshot(self) -> SessionSnapshot:
        """The latest HUD state."""
        ...

    def arm_q(self) -> np.ndarray | None:
        """The arm's measured joint positions in [rad], shape (n,); None with nothing loaded."""
        ...

    def counters(self) -> dict[str, Any]:
        """The running counts at one instant (see :meth:`LiveSession.counters`)."""
        ...

    @property
    def timing(self) -> TimingStats: ...

    def real_time_factor(self) -> float: ...

    def stream_stats(self) -> StreamStats: ...

    def viewer_clients(self) -> int: ...

    async def serve_viewer(self, websocket: Any) -> None:
        """Relay an authorised, not yet accepted browser websocket to the session's viewer until
        either side closes (closed at once when there is no scene to show)."""
        ...

    @property
    def last_error(self) -> str | None: ...
