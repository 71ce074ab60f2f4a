"""The task interface and registry, in the style of dm_control's suite.

A task is registered with :func:`register_task` and is, side by side:

* its scene builder (:meth:`Task.build`): objects and fixtures added to the spec;
* its seeded reset (:meth:`Task.reset`): where the objects start;
* its success predicate, subtask outcomes and involuntary-reset detector (:meth:`Task.evaluate`);
* its default time limit (:attr:`Task.time_limit_s`) and default robot (:attr:`Task.default_robot`);
* its scripted expert (:meth:`Task.expert_plan`): end-effector waypoints for demonstrations.

World frame: the robot base is at the origin, z up, on a table whose top is the plane z = 0 and
which spans ``TABLE_X`` by ``TABLE_Y``; the robot faces +x. An object below ``FELL_OFF_Z`` has fallen
off the table.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import ClassVar

import mujoco
import numpy as np

from server.kernel.registry import Registry
from server.sim.robots import RobotInfo

TABLE_X = (-0.35, 0.95)  # [m] table extent along x
TABLE_Y = (-0.75, 0.75)  # [m] table extent along y
TABLE_THICKNESS = 0.05  # [m]
FLOOR_Z = -0.75  # [m] floor height below the table top
FELL_OFF_Z = -0.08  # [m] an object centre below this has left the table


@dataclass(frozen=True)
class Waypoint:
    """One step of a scripted expert's plan.

    Attributes:
        position: End-effector target in the world frame in [m], shape (3,).
        rotation: End-effector target orientation as a 3x3 matrix, or None to keep the current one.
        gripper: Gripper command in [0, 1] (0 open, 1 closed), applied while moving.
        hold_s: Time to wait at the target once reached, in [s].
        tolerance_m: Distance at which the target counts as reached, in [m].
        max_speed: Cap on the end-effector speed towards the target, in [m/s].
    """

    position: np.ndarray
    rotation: np.ndarray | None = None
    gripper: float = 0.0
    hold_s: float = 0.0
    tolerance_m: float = 0.01
    max_speed: float = 0.25


@dataclass
class TaskStatus:
    """What :meth:`Task.evaluate` reports about the current state.

    Attributes:
        subtasks: Progress flags in the order of :attr:`Task.subtask_names`; once true, the loop keeps
            them true for the rest of the trial (it records the first time each is reached).
        success: The task is complete.
        outcome: One of :attr:`Task.outcomes`.
        involuntary_reset: A reason ("object_fell", "collision_barrier", ...) when the episode must
            be reset involuntarily, else None.
        metrics: Task-specific counts, such as ``beans_in_bowl``.
    """

    subtasks: dict[str, bool]
    success: bool
    outcome: str
    involuntary_reset: str | None = None
    metrics: dict[str, float] = field(default_factory=dict)


@dataclass
class SceneHandles:
    """Ids of the compiled scene that a task needs at run time; filled by the scene builder."""

    model: mujoco.MjModel
    data: mujoco.MjData
    robot: RobotInfo
    arm_qpos_adr: np.ndarray  # (n,)
    arm_dof_adr: np.ndarray  # (n,)
    ee_site_id: int
    arm_body_ids: frozenset[int]
    finger_geom_ids: frozenset[int]


class Task(abc.ABC):
    """A teleoperation task. Subclasses set the class attributes and implement the methods.

    Lifecycle: the scene builder calls :meth:`build` once on a fresh spec, compiles it, calls
    :meth:`bind` with the compiled handles, then :meth:`reset` at the start of every episode and
    :meth:`evaluate` while it runs (at a few tens of Hz, not necessarily every tick).
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    default_robot: ClassVar[str] = "panda"
    time_limit_s: ClassVar[float] = 60.0
    subtask_names: ClassVar[tuple[str, ...]] = ()
    outcomes: ClassVar[tuple[str, ...]] = ("complete", "partial", "failed")
    #: Bodies with free joints whose poses go into every tick record.
    object_names: ClassVar[tuple[str, ...]] = ()

    @abc.abstractmethod
    def build(self, spec: mujoco.MjSpec, robot: RobotInfo) -> None:
        """Add the task's objects and fixtures to ``spec`` (the table and robot are already there)."""

    def bind(self, handles: SceneHandles) -> None:
        """Cache ids from the compiled model. The default keeps the handles as ``self.h``."""
        self.h = handles

    @abc.abstractmethod
    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        """Place the objects for a new episode; must depend only on ``rng``."""

    @abc.abstractmethod
    def evaluate(self, data: mujoco.MjData) -> TaskStatus:
        """Success, subtasks, outcome and involuntary-reset reason for the current state."""

    @abc.abstractmethod
    def expert_plan(self, data: mujoco.MjData, rng: np.random.Generator) -> list[Waypoint]:
        """End-effector waypoints that complete the task from the current (just reset) state."""


TASKS: Registry[type[Task]] = Registry("task")


def register_task(cls: type[Task]) -> type[Task]:
    """Class decorator: register a task class under ``cls.name``."""
    TASKS.add(cls.name, cls)
    return cls


def get_task(name: str) -> type[Task]:
    return TASKS.get(name)


def task_names() -> list[str]:
    return TASKS.names()
