"""What a live trial is and what it leaves: the spec a session loads and the result it hands on.

These types are the whole contract between a session and the code that records trials
(:mod:`server.services.participation`): a :class:`TrialSpec` goes in, a :class:`TrialResult` comes
out, whether the trial ran in a :class:`~server.live.session.LiveSession`, in a child process, or
headless in a pilot.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from server.kernel.errors import TeleopStudyError

if TYPE_CHECKING:
    from server.control.loop import ControlLoop

Interruption = Literal["disconnect", "input_lost", "experimenter", "server_stop"]


class LiveSessionError(TeleopStudyError):
    """A live session was asked for something it cannot do in its current state."""


@dataclass(frozen=True)
class TrialSpec:
    """What a trial runs. Everything except ``label`` stays on the server.

    Attributes:
        key: The participant's step key (``b1.c2.test.1``) or any unique name.
        task: Registered task name.
        robot: Registered robot name; None for the task's default.
        map: Registered action map name.
        config: The map's config fields.
        checkpoint: Trained weights of a learned map, or None.
        time_limit_s: Trial time limit in [s]; None for the task's.
        allow_reset: Whether the reset button works.
        label: The neutral label shown to the participant ("Interface A").
        seed: Seeds the scene's first episode (and through it every reset).
        record_demo: Keep (state, commanded velocity) tuples for a demonstration episode.
    """

    key: str
    task: str
    map: str
    robot: str | None = None
    config: dict[str, Any] | None = None
    checkpoint: str | None = None
    time_limit_s: float | None = None
    allow_reset: bool = True
    label: str = ""
    seed: int = 0
    record_demo: bool = False


@dataclass
class TickChunk:
    """Ticks of a running trial handed on while it runs (one second of them by default), so that a
    crash loses at most that much.

    Attributes:
        seq: The tick batch number (0, 1, ...; the trial's :class:`TrialResult` continues the count).
        ticks: The rows, one array per column (as :attr:`TrialResult.ticks`).
    """

    seq: int
    ticks: dict[str, np.ndarray]


@dataclass
class TrialResult:
    """A finished (or interrupted) trial, as the loop recorded it.

    Attributes:
        key: The spec's key.
        spec: The spec that ran.
        end_reason: ``success``, ``timeout``, ``participant`` or ``aborted``.
        interruption: Why an ``aborted`` trial stopped (``disconnect``, ``input_lost``,
            ``experimenter``, ``server_stop``), else None.
        success: The task's success predicate held.
        outcome: The task's outcome label.
        duration_s: Trial time at the end, in [s].
        subtasks: Subtask name -> reached.
        metrics: The task's metrics at the end.
        events: Loop events, dicts {t, kind, detail}.
        ticks: The tick log, one array per column (see ``server.control.loop.TickLog``).
        mode_labels: HUD names of the map's modes.
        started_at: Wall-clock start, in [s] since the epoch.
        ended_at: Wall-clock end, in [s] since the epoch.
        demo: For ``record_demo`` specs, the episode arrays ``t``, ``q``, ``qdot``, ``gripper``,
            ``ee_pos`` (see ``server.sim.demos``), else None.
        number: The session's count of results so far, this one included (1, 2, ...).
        timing: The simulation thread's pacing over the trial (None for a trial not run live):
            ``ticks`` run, ``missed_ticks`` (finished after their deadline), ``skipped_ticks``
            (dropped to catch up), ``wall_s``, ``real_time_factor`` (trial time over wall time),
            ``rate_hz``, ``input_to_pose_ms`` (each move from rest: message received to the
            first pose frame pushed with it) and ``missed_at_s`` (the trial time of each missed
            tick, the first 500).
        first_tick_batch: The tick batch number :attr:`ticks` starts at: the batches before it were
            handed on during the trial (:class:`TickChunk`), so ``ticks`` holds only the rest.
    """

    key: str
    spec: TrialSpec
    end_reason: str
    interruption: Interruption | None
    success: bool
    outcome: str
    duration_s: float
    subtasks: dict[str, bool]
    metrics: dict[str, float]
    events: list[dict[str, Any]]
    ticks: dict[str, np.ndarray]
    mode_labels: list[str]
    started_at: float
    ended_at: float
    demo: dict[str, np.ndarray] | None = None
    number: int = 0
    timing: dict[str, Any] | None = None
    first_tick_batch: int = 0

    @property
    def interrupted(self) -> bool:
        return self.interruption is not None

    @classmethod
    def from_loop(
        cls,
        spec: TrialSpec,
        loop: ControlLoop,
        *,
        interruption: Interruption | None,
        mode_labels: list[str],
        started_at: float,
        ticks: dict[str, np.ndarray],
        demo: dict[str, np.ndarray] | None = None,
        number: int = 0,
        timing: dict[str, Any] | None = None,
        first_tick_batch: int = 0,
    ) -> TrialResult:
        """The result of the trial that ``loop`` has just ended (its status and events as they stand)."""
        status = loop.status
        return cls(
            key=spec.key,
            spec=spec,
            end_reason=status.end_reason or "aborted",
            interruption=interruption,
            success=bool(status.success) and interruption is None,
            outcome=status.outcome,
            duration_s=float(status.trial_time_s),
            subtasks=dict(status.subtasks),
            metrics=dict(status.metrics),
            events=[e.as_dict() for e in loop.events],
            ticks=ticks,
            mode_labels=mode_labels,
            started_at=started_at,
            ended_at=time.time(),
            demo=demo,
            number=number,
            timing=timing,
            first_tick_batch=first_tick_batch,
        )


@dataclass(frozen=True)
class SceneInfo:
    """What callers outside the simulation need of the loaded scene.

    Attributes:
        robot_name: Registered robot name.
        joint_names: The arm's joints, in order.
        q_home: The arm's home configuration in [rad], shape (n,).
    """

    robot_name: str
    joint_names: list[str]
    q_home: np.ndarray

