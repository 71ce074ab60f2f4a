"""Demonstration recording: the (state, commanded velocity) rows of a trial, and an experimenter's
run of such trials, kept as episodes for ``teleop-study train``.

* :class:`DemoTrace` is what a session keeps of a running trial whose spec asks for
  ``record_demo``; it becomes the result's ``demo`` arrays.
* :class:`DemoRecorder` is one experimenter's demonstration run (the dashboard's ``/dashboard/demos``):
  a live session driving a task with :data:`DEMO_MAP`, the episodes kept so far, and saving them with
  :func:`server.sim.demos.save_demos`.
"""

from __future__ import annotations

import datetime as dt
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from server.control.loop import Command, ControlLoop
from server.live.trial import LiveSessionError, TrialResult, TrialSpec
from server.sim.demos import Episode, save_demos
from server.sim.tasks import get_task

if TYPE_CHECKING:
    from server.live.contract import SessionHandle
    from server.live.manager import SessionManager

#: The map an experimenter drives demonstrations with.
DEMO_MAP = "cartesian_ms"
#: An episode shorter than this many ticks is discarded.
MIN_EPISODE_TICKS = 50


class DemoTrace:
    """One attempt's demonstration rows: trial time, q (n,), commanded qdot (n,), gripper, ee_pos (3,)."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []

    def record(self, loop: ControlLoop, q_before: np.ndarray, command: Command, rate_hz: float) -> None:
        """Add the tick that just ran (``q_before``: the target before it, in [rad]); a reset breaks the
        episode's continuity, so nothing after the attempt's first reset is kept."""
        if any(e.kind.startswith("reset") for e in loop.events):
            return
        self.rows.append(
            np.concatenate(
                [
                    [loop.status.trial_time_s],
                    q_before,
                    (loop.q_target - q_before) * rate_hz,
                    [command.gripper],
                    loop.scene.ee_position(),
                ]
            )
        )

    def episode(self, n_joints: int) -> dict[str, np.ndarray] | None:
        """The rows as episode arrays ``t``, ``q``, ``qdot``, ``gripper``, ``ee_pos``; None when empty."""
        if not self.rows:
            return None
        rows = np.asarray(self.rows)
        n = n_joints
        return {
            "t": rows[:, 0],
            "q": rows[:, 1 : 1 + n],
            "qdot": rows[:, 1 + n : 1 + 2 * n],
            "gripper": rows[:, 1 + 2 * n],
            "ee_pos": rows[:, 2 + 2 * n : 5 + 2 * n],
        }


class DemoRecorder:
    """One experimenter's demonstration run: a live session on ``task`` with :data:`DEMO_MAP` and the
    episodes recorded so far (kept in memory until saved).

    Args:
        manager: The app's session manager (the run's session is ``demo:<username>``).
        username: The experimenter.
        task: Registered task name.
        robot: Registered robot name; None for the task's default.
    """

    def __init__(self, manager: SessionManager, username: str, task: str, robot: str | None) -> None:
        self.manager = manager
        self.username = username
        self.task = task
        self.robot = robot
        self.key = f"demo:{username}"
        self.episodes: list[Episode] = []
        self.discarded = 0
        self.number = 0  # episodes started, kept or not
        self.seed = int(time.time()) % 100_000
        self.session: SessionHandle = manager.get_or_create(self.key, on_trial_end=self._on_end)
        self.session.load(self._spec())

    def _spec(self) -> TrialSpec:
        self.seed += 1
        self.number += 1
        return TrialSpec(key=f"demo.{self.number}", task=self.task, robot=self.robot,
                         map=DEMO_MAP, seed=self.seed, record_demo=True, time_limit_s=get_task(self.task).time_limit_s)

    def _on_end(self, result: TrialResult) -> None:
        demo = result.demo
        kept = (
            demo is not None and not result.interrupted and result.end_reason != "aborted"
            and len(demo["t"]) >= MIN_EPISODE_TICKS
            and not any(e["kind"].startswith("reset") for e in result.events)
        )
        next_spec = self._spec()
        self.session.load(next_spec)  # ready for the next episode before the count changes
        if kept:
            self.episodes.append(Episode(**demo, seed=result.spec.seed, success=result.success))
        else:
            self.discarded += 1

    def save(self, data_dir: Path) -> Path:
        """Write the kept episodes under ``data_dir/demos/<task>-browser-<UTC stamp>``; returns that path."""
        if not self.episodes:
            raise LiveSessionError("no episodes recorded yet")
        scene = self.session.scene_info()
        if scene is None:
            raise LiveSessionError("the demonstration session has no scene loaded")
        stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        out = Path(data_dir) / "demos" / f"{self.task}-browser-{stamp}"
        save_demos(out, self.episodes, task=self.task, robot=scene.robot_name,
                   joint_names=scene.joint_names, tick_rate_hz=self.session.rate_hz, source="browser")
        return out

    def close(self) -> None:
        self.manager.destroy(self.key)
