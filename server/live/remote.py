"""What every handle on a live session held elsewhere shares: the process handle
(:class:`~server.live.worker.SessionProcess`) and the Ray handle
(:class:`~server.cluster.sessions.RaySession`).

Such a handle keeps what the session last reported (the HUD snapshot and the counters) and
forwards each call to it. :class:`RemoteHandle` has the calls and the readings; a subclass supplies
the transport (``_call``, ``_send_input``) and the lifecycle, presence and viewer.
:class:`RemoteInput` is the handle's input channel: it forwards each sample and answers
:meth:`~RemoteInput.sample` locally (what was last sent, and how long ago).
"""

from __future__ import annotations

import collections
import time
from typing import Any

import numpy as np

from server.control.loop import Command
from server.live.input import InputSample
from server.live.pacing import TimingStats
from server.live.snapshot import IDLE, SessionSnapshot
from server.live.streaming import StreamStats
from server.live.trial import Interruption, LiveSessionError, SceneInfo, TrialSpec


class RemoteInput:
    """A handle's side of the input channel (see the module docstring)."""

    def __init__(self, owner: RemoteHandle, watchdog_s: float) -> None:
        self._owner = owner
        self.watchdog_s = watchdog_s
        self._latest = Command()
        self._received_at: float | None = None

    def submit(self, command: Command, *, received_at: float | None = None) -> None:
        now = time.monotonic() if received_at is None else received_at
        self._latest, self._received_at = command, now
        try:
            self._owner._send_input(command, now)
        except LiveSessionError:
            pass  # the session was stopped (its participant finished): the input goes nowhere, as in a thread

    def clear(self) -> None:
        self._latest, self._received_at = Command(gripper=self._latest.gripper), None

    def sample(self, now: float | None = None) -> InputSample:
        now = time.monotonic() if now is None else now
        latest, received = self._latest, self._received_at
        age = None if received is None else now - received
        return InputSample(axes=latest.axes, trigger=latest.gripper, mode=bool(latest.mode), reset=bool(latest.reset),
                           start=bool(latest.start), age_s=age, watchdog=age is None or age > self.watchdog_s)

    @property
    def watchdog_trips(self) -> int:
        return int(self._owner._counters.get("watchdog_trips", 0))

    @property
    def messages(self) -> int:
        return int(self._owner._counters.get("messages", 0))


class RemoteHandle:
    """The calls and readings of a handle on a session held elsewhere (see the module docstring).

    A subclass calls :meth:`_init_remote` and implements ``_call(name, *args)`` (a call of the
    session's method ``name``, raising :class:`LiveSessionError` when it cannot be made) and
    ``_send_input(command, received_at)``.
    """

    session_id: str
    rate_hz: float
    viewer_port: int | None

    def _init_remote(self, options: dict[str, Any]) -> None:
        self.rate_hz = float(options.get("rate_hz", 100.0))
        self.input = RemoteInput(self, float(options.get("watchdog_s", 0.1)))
        self._spec: TrialSpec | None = None
        self._scene_info: SceneInfo | None = None
        self._snapshot: SessionSnapshot = IDLE
        self._counters: dict[str, Any] = {}
        self._local_error: str | None = None

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:  # pragma: no cover - the subclass's
        raise NotImplementedError

    def _send_input(self, command: Command, received_at: float) -> None:  # pragma: no cover - the subclass's
        raise NotImplementedError

    # ---- the loaded trial ------------------------------------------------------------------------

    def unload(self) -> None:
        self._call("unload")
        self._spec = None
        self._scene_info = None

    @property
    def spec(self) -> TrialSpec | None:
        return self._spec

    def scene_info(self) -> SceneInfo | None:
        return self._scene_info

    @property
    def last_error(self) -> str | None:
        return self._local_error or self._counters.get("last_error")

    # ---- trial control ---------------------------------------------------------------------------

    def start_trial(self) -> None:
        self._call("start_trial")

    def end_trial(self) -> None:
        self._call("end_trial")

    def abort_trial(self) -> None:
        self._call("abort_trial")

    def reset_episode(self) -> None:
        self._call("reset_episode")

    def interrupt_trial(self, why: Interruption) -> bool:
        try:
            return bool(self._call("interrupt_trial", why))
        except LiveSessionError:
            return False

    # ---- readings --------------------------------------------------------------------------------

    def snapshot(self) -> SessionSnapshot:
        return self._snapshot

    def arm_q(self) -> np.ndarray | None:
        return self._call("arm_q")

    def counters(self) -> dict[str, Any]:
        """Fresh counters from the session (one round trip)."""
        return self._call("counters")

    def viewer_clients(self) -> int:
        return int(self._counters.get("viewer_clients", 0))

    def stream_stats(self) -> StreamStats:
        stats = StreamStats()
        stats.frames = int(self._counters.get("stream_frames", 0))
        stats.total_s = float(self._counters.get("stream_total_s", 0.0))
        return stats

    @property
    def timing(self) -> TimingStats:
        timing = TimingStats()
        timing.ticks = int(self._counters.get("ticks", 0))
        timing.missed = int(self._counters.get("missed", 0))
        timing.skipped = int(self._counters.get("skipped", 0))
        return timing

    def real_time_factor(self) -> float:
        return float(self._counters.get("real_time_factor", float("nan")))

    @property
    def latencies(self) -> collections.deque:
        """The session's input-to-pose latencies in [s] (one round trip: the state the session
        publishes leaves them out)."""
        return collections.deque(self.counters().get("latencies_s", ()), maxlen=1000)


__all__ = ["RemoteHandle", "RemoteInput"]
