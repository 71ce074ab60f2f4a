"""The HUD state of a live session, typed: what the participant's page, the dashboard, the session
manager and the pilots read of a session, refreshed every few ticks.

:class:`SessionSnapshot` is immutable; a session replaces its snapshot rather than changing it, so a
reader on another thread always sees one consistent instant. :meth:`SessionSnapshot.to_json` is
the wire form (the dict the browser's status messages and the dashboard's status JSON are built
from); its keys and their order are part of the pages' contract.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from server.live.trial import Interruption, TrialResult

if TYPE_CHECKING:
    from server.control.loop import ControlLoop
    from server.live.trial import TrialSpec
    from server.sim.scene import Scene

SessionState = Literal["idle", "ready", "running", "ended"]


@dataclass(frozen=True)
class SubtaskProgress:
    """One subtask of the loaded task and whether the running trial has reached it."""

    name: str
    done: bool


@dataclass(frozen=True)
class Observation:
    """What a simulated participant observes in place of the rendered scene.

    Attributes:
        q: The arm's measured joint positions in [rad], rounded to 1e-5.
        q_target: The loop's target joint positions in [rad], rounded to 1e-5.
        episode_seed: Seed of the current episode (changes with every reset).
    """

    q: list[float]
    q_target: list[float]
    episode_seed: int

    def to_json(self) -> dict[str, Any]:
        return {"q": list(self.q), "q_target": list(self.q_target), "episode_seed": self.episode_seed}


@dataclass(frozen=True)
class TrialEnd:
    """How the last attempt on the loaded trial ended, and whether its result is stored yet.

    Attributes:
        number: The session's result count at this end (matches :attr:`TrialResult.number`).
        key: The trial's step key.
        reason: ``success``, ``timeout``, ``participant`` or ``aborted``.
        interrupted: Whether the attempt was interrupted (kept, flagged and repeated).
        interruption: Why, for an interrupted attempt.
        success: The task's success predicate held.
        outcome: The task's outcome label.
        saved: The result is stored.
        error: Storing the result failed.
    """

    number: int
    key: str
    reason: str
    interrupted: bool
    interruption: Interruption | None
    success: bool
    outcome: str
    saved: bool = False
    error: bool = False

    @classmethod
    def of(cls, result: TrialResult) -> TrialEnd:
        return cls(
            number=result.number, key=result.key, reason=result.end_reason, interrupted=result.interrupted,
            interruption=result.interruption, success=result.success, outcome=result.outcome,
        )

    def delivered(self, *, saved: bool) -> TrialEnd:
        """This end once its result was stored (``saved``) or storing it failed."""
        return dataclasses.replace(self, saved=saved, error=not saved)

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class SessionSnapshot:
    """A live session's HUD state at one instant.

    ``idle`` snapshots (nothing loaded) carry only ``state`` and ``connected``; the trial fields
    are None there.

    Attributes:
        state: ``idle`` (nothing loaded), ``ready``, ``running`` or ``ended``.
        connected: A participant's input connection is open (None before the session reports).
        key: The loaded trial's step key.
        label: Its neutral label ("Interface A").
        time_left_s: Trial time left in [s] (the whole limit before the start, 0 once ended).
        time_limit_s: The trial's time limit in [s].
        trial_time_s: Trial time so far in [s].
        mode: The map's current mode.
        n_modes: How many modes the map has.
        mode_label: The mode's HUD name, None for a one-mode map.
        subtasks: The task's subtasks, in order.
        allow_reset: Whether the reset button works.
        resets: Resets in the running trial.
        observation: For a simulated participant's session only, what it observes.
        last_end: How the last attempt on this load ended, if one did.
    """

    state: SessionState
    connected: bool | None = None
    key: str | None = None
    label: str | None = None
    time_left_s: float | None = None
    time_limit_s: float | None = None
    trial_time_s: float | None = None
    mode: int | None = None
    n_modes: int | None = None
    mode_label: str | None = None
    subtasks: tuple[SubtaskProgress, ...] = ()
    allow_reset: bool | None = None
    resets: int | None = None
    observation: Observation | None = None
    last_end: TrialEnd | None = None

    @property
    def running(self) -> bool:
        return self.state == "running"

    def to_json(self) -> dict[str, Any]:
        """The wire form (a fresh dict): the keys a snapshot of its state has, in their fixed order."""
        if self.state == "idle":
            return {"state": "idle"} if self.connected is None else {"state": "idle", "connected": self.connected}
        wire: dict[str, Any] = {
            "state": self.state,
            "key": self.key,
            "label": self.label,
            "connected": self.connected,
            "time_left_s": self.time_left_s,
            "time_limit_s": self.time_limit_s,
            "trial_time_s": self.trial_time_s,
            "mode": self.mode,
            "n_modes": self.n_modes,
            "mode_label": self.mode_label,
            "subtasks": [{"name": s.name, "done": s.done} for s in self.subtasks],
            "allow_reset": self.allow_reset,
            "resets": self.resets,
        }
        if self.observation is not None:
            wire["observation"] = self.observation.to_json()
        if self.last_end is not None:
            wire["last_end"] = self.last_end.to_json()
        return wire


IDLE = SessionSnapshot(state="idle")


def trial_snapshot(
    spec: TrialSpec,
    loop: ControlLoop,
    scene: Scene,
    mode_labels: list[str],
    *,
    ended: bool,
    connected: bool,
    observe: bool,
    last_end: TrialEnd | None,
) -> SessionSnapshot:
    """The snapshot of a loaded trial as ``loop`` stands (``ended``: the trial has a final result)."""
    status = loop.status
    if status.trial_active:
        state: SessionState = "running"
    elif ended:
        state = "ended"
    else:
        state = "ready"
    mode = int(loop.mode)
    if status.subtasks:
        subtasks = tuple(SubtaskProgress(name, bool(done)) for name, done in status.subtasks.items())
    else:
        subtasks = tuple(SubtaskProgress(name, False) for name in scene.task.subtask_names)
    observation = None
    if observe:
        observation = Observation(
            q=[round(float(v), 5) for v in scene.arm_q()],
            q_target=[round(float(v), 5) for v in loop.q_target],
            episode_seed=int(loop.episode_seed),
        )
    return SessionSnapshot(
        state=state,
        key=spec.key,
        label=spec.label,
        connected=connected,
        time_left_s=round(float(status.time_left_s if status.trial_active else loop.time_limit_s), 2)
        if state != "ended"
        else 0.0,
        time_limit_s=float(loop.time_limit_s),
        trial_time_s=round(float(status.trial_time_s), 2),
        mode=mode,
        n_modes=int(loop.n_modes),
        mode_label=mode_labels[mode] if loop.n_modes > 1 else None,
        subtasks=subtasks,
        allow_reset=spec.allow_reset,
        resets=sum(1 for e in loop.events if e.kind.startswith("reset")) if status.trial_active else 0,
        observation=observation,
        last_end=last_end,
    )
