"""The fixed-rate teleoperation loop that serves both participants and scripts.

Each :meth:`ControlLoop.tick`, in order:

1. takes the latest :class:`Command` (validated at construction: axes in [-1, 1], clipped to norm ≤ 1;
   gripper in [0, 1]; mode, reset and start/stop buttons, edge-triggered);
2. asks the action map for joint velocities (or takes a script's joint velocities directly);
3. clips them to the robot's velocity limits and so that no joint comes within ``limit_margin`` of a
   position limit;
4. Euler-integrates them into the position targets ``q_target += τ q_dot``;
5. steps the physics ``substeps`` times;
6. appends a tick record (see :class:`TickLog`).

The state given to the map is the integrated target q, so the system is exactly the thesis's
``x(t+τ) = x(t) + τ f(x(t), a(t))``; the position servos track it. If the arm is blocked (in contact),
the target is held within ``max_tracking_error`` of the measured q so it cannot wind up.

Mode switches, resets and subtask completions are recorded as events. The task is evaluated every
``evaluate_every`` ticks (success, subtasks, involuntary resets), and the trial's time limit is
enforced here, on the server's clock of simulated time.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from models.base import ActionMap
from server.kernel.errors import ConfigError, InvalidInputError
from server.sim.scene import Scene
from server.sim.servo import JOINT_LIMIT_MARGIN_RAD


@dataclass(frozen=True, slots=True)
class Command:
    """One sample of the participant's (or a script's) input, validated on construction.

    Attributes:
        axes: The two joystick axes, each in [-1, 1]; axis 0 is right (+), axis 1 forward (+).
        gripper: Gripper command in [0, 1] (0 open, 1 closed), e.g. the trigger.
        mode: Mode button held.
        reset: Reset button held.
        start: Start/stop button held (the loop ignores it; see :mod:`server.web.input_pump`).
    """

    axes: tuple[float, float] = (0.0, 0.0)
    gripper: float = 0.0
    mode: bool = False
    reset: bool = False
    start: bool = False

    def __post_init__(self) -> None:
        axes = self.axes
        if not isinstance(axes, (tuple, list, np.ndarray)) or len(axes) != 2:
            raise InvalidInputError(f"axes must be a pair of numbers, got {axes!r}")
        try:
            a0, a1 = float(axes[0]), float(axes[1])
            gripper = float(self.gripper)
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"axes and gripper must be numbers, got axes={axes!r}, gripper={self.gripper!r}"
            ) from None
        for name, value in (("axes[0]", a0), ("axes[1]", a1)):
            if not math.isfinite(value):
                raise InvalidInputError(f"{name} must be finite, got {value!r}")
            if not -1.0 <= value <= 1.0:
                raise InvalidInputError(f"{name} must be in [-1, 1], got {value!r}")
        if not math.isfinite(gripper) or not 0.0 <= gripper <= 1.0:
            raise InvalidInputError(f"gripper must be a finite number in [0, 1], got {gripper!r}")
        for name in ("mode", "reset", "start"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InvalidInputError(f"{name} must be a boolean, got {getattr(self, name)!r}")
        object.__setattr__(self, "axes", (a0, a1))
        object.__setattr__(self, "gripper", gripper)

    def clipped_axes(self) -> np.ndarray:
        """The axes scaled into the unit disc, shape (2,)."""
        a0, a1 = self.axes
        norm = math.hypot(a0, a1)
        if norm > 1.0:
            return np.array([a0 / norm, a1 / norm])
        return np.array([a0, a1])


NEUTRAL = Command()


@dataclass(frozen=True)
class LoopConfig:
    """Timing and safety settings of the loop.

    Attributes:
        rate_hz: Tick rate in [Hz].
        substeps: Physics steps per tick; the physics timestep is 1 / (rate_hz * substeps) [s].
        limit_margin: Joints stop this far from their position limits, in [rad].
        max_tracking_error: How far the target may lead the measured q, in [rad].
        evaluate_every: Ticks between task evaluations (success, subtasks, involuntary resets).
        time_limit_s: Trial time limit in [s]; None takes the task's default.
    """

    rate_hz: float = 100.0
    substeps: int = 5
    limit_margin: float = JOINT_LIMIT_MARGIN_RAD
    max_tracking_error: float = 0.2
    evaluate_every: int = 5
    time_limit_s: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 2000.0):
            raise ConfigError(f"rate_hz must be in [1, 2000], got {self.rate_hz!r}")
        if not (isinstance(self.substeps, int) and 1 <= self.substeps <= 100):
            raise ConfigError(f"substeps must be an integer in [1, 100], got {self.substeps!r}")
        if not (isinstance(self.evaluate_every, int) and self.evaluate_every >= 1):
            raise ConfigError(f"evaluate_every must be a positive integer, got {self.evaluate_every!r}")
        if self.time_limit_s is not None and not (
            math.isfinite(self.time_limit_s) and self.time_limit_s > 0
        ):
            raise ConfigError(f"time_limit_s must be positive, got {self.time_limit_s!r}")

    @property
    def tick_s(self) -> float:
        return 1.0 / self.rate_hz

    def position_bounds(self, robot) -> tuple[np.ndarray, np.ndarray]:
        """The joint positions the loop keeps ``robot``'s arm within: its limits, ``limit_margin``
        inside, (lower, upper) in [rad]."""
        return robot.q_lower + self.limit_margin, robot.q_upper - self.limit_margin


class TickLog:
    """Tick records, kept raw on the hot path and expanded into named columns on demand.

    Each tick appends one row of a growing float64 array: the trial time, the raw input, the mode,
    the whole ``qpos`` and ``qvel`` of the scene and the commanded joint velocities. That is a
    handful of memory copies per tick; the end-effector pose and the object poses are functions of
    ``qpos`` and are computed by forward kinematics only when :meth:`as_dict` is called.

    The expanded columns (:meth:`columns`) are ``t``, ``axis_0``, ``axis_1``, ``gripper_cmd``,
    ``button_mode``, ``button_reset``, ``button_start``, ``mode``, ``q_i``, ``qdot_i`` (measured),
    ``qdot_cmd_i`` (commanded), ``ee_x/y/z``, ``ee_qw/qx/qy/qz``, ``gripper_pos`` (finger opening in
    [m]) and, for each task object, ``obj_<name>_x/y/z/qw/qx/qy/qz``.
    """

    HEADER = ("t", "axis_0", "axis_1", "gripper_cmd", "button_mode", "button_reset", "button_start", "mode")

    def __init__(self, scene: Scene, capacity: int = 4096) -> None:
        self._model = scene.model
        self._handles = scene.handles
        self._object_names = tuple(scene.task.object_names)
        self._object_ids = np.asarray(scene.object_body_ids, dtype=int)
        self._finger_qadr = int(scene.model.joint("finger_left_joint").qposadr[0])
        n, nq, nv = scene.robot.n_joints, scene.model.nq, scene.model.nv
        self.n_joints = n
        h = len(self.HEADER)
        self.qpos_cols = slice(h, h + nq)
        self.qvel_cols = slice(h + nq, h + nq + nv)
        self.cmd_cols = slice(h + nq + nv, h + nq + nv + n)
        self._data = np.zeros((capacity, h + nq + nv + n))
        self._n = 0
        #: The kinematics' scratch state, made at the first expansion (a log may be expanded on
        #: a delivery thread while the loop's thread records; one expansion at a time).
        self._scratch: mujoco.MjData | None = None
        self._scratch_lock = threading.Lock()

    def columns(self) -> list[str]:
        n = self.n_joints
        cols = list(self.HEADER)
        cols += [f"q_{i}" for i in range(n)]
        cols += [f"qdot_{i}" for i in range(n)]
        cols += [f"qdot_cmd_{i}" for i in range(n)]
        cols += ["ee_x", "ee_y", "ee_z", "ee_qw", "ee_qx", "ee_qy", "ee_qz", "gripper_pos"]
        for name in self._object_names:
            cols += [f"obj_{name}_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
        return cols

    def __len__(self) -> int:
        return self._n

    def next_row(self) -> np.ndarray:
        """A view of the next raw row to fill; grows the buffer when full."""
        if self._n == self._data.shape[0]:
            self._data = np.concatenate([self._data, np.zeros_like(self._data)])
        row = self._data[self._n]
        self._n += 1
        return row

    def raw(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """The raw rows ``start:stop`` so far (header, qpos, qvel, commanded velocity), a copy."""
        return self._data[start : self._n if stop is None else min(stop, self._n)].copy()

    def array(self) -> np.ndarray:
        """The expanded records, shape (ticks, len(columns()))."""
        return self.expand(self._data[: self._n])

    def expand(self, raw: np.ndarray) -> np.ndarray:
        """Raw rows (from :meth:`raw`) expanded into the records, shape (rows, len(columns())): the
        kinematics run here, so a caller may expand rows off the simulation thread."""
        h = self._handles
        qpos, qvel = raw[:, self.qpos_cols], raw[:, self.qvel_cols]
        n, ids = len(raw), self._object_ids
        # Per row only what needs the row's kinematics is copied out; the columns are built from
        # those arrays afterwards (once per chunk rather than once per row).
        ee_pos, ee_mat = np.empty((n, 3)), np.empty((n, 9))
        obj_pos, obj_quat = np.empty((n, len(ids), 3)), np.empty((n, len(ids), 4))
        with self._scratch_lock:
            if self._scratch is None:
                self._scratch = mujoco.MjData(self._model)  # kinematics read qpos (and mocap) only
            scratch, model, site = self._scratch, self._model, h.ee_site_id
            for i in range(n):
                scratch.qpos[:] = qpos[i]
                mujoco.mj_kinematics(model, scratch)
                ee_pos[i] = scratch.site_xpos[site]
                ee_mat[i] = scratch.site_xmat[site]
                if len(ids):
                    obj_pos[i] = scratch.xpos[ids]
                    obj_quat[i] = scratch.xquat[ids]
        ee_quat = np.empty((n, 4))
        for i in range(n):
            mujoco.mju_mat2Quat(ee_quat[i], ee_mat[i])
        fingers = 2.0 * qpos[:, self._finger_qadr : self._finger_qadr + 1]
        objects = np.concatenate([obj_pos, obj_quat], axis=2).reshape(n, 7 * len(ids))  # x y z qw qx qy qz each
        kinematic = np.hstack([ee_pos, ee_quat, fingers, objects])  # ee pose, gripper, objects
        return np.hstack(
            [
                raw[:, : len(self.HEADER)],
                qpos[:, h.arm_qpos_adr],
                qvel[:, h.arm_dof_adr],
                raw[:, self.cmd_cols],
                kinematic,
            ]
        )

    def as_dict(self, start: int = 0) -> dict[str, np.ndarray]:
        """The expanded records from row ``start`` on, as one array per column."""
        return self.columns_of(self._data[start : self._n])

    def columns_of(self, raw: np.ndarray) -> dict[str, np.ndarray]:
        """Raw rows expanded (see :meth:`expand`) as one array per column."""
        table = self.expand(raw)
        return {name: table[:, i].copy() for i, name in enumerate(self.columns())}

    def clear(self) -> None:
        self._n = 0


@dataclass
class Event:
    """Something that happened during a trial. ``t`` is trial time in [s]."""

    t: float
    kind: str
    detail: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"t": self.t, "kind": self.kind, "detail": self.detail}


@dataclass
class LoopStatus:
    """What the loop reports after each tick (for HUDs and scripts)."""

    trial_active: bool = False
    trial_time_s: float = 0.0
    time_left_s: float = 0.0
    mode: int = 0
    subtasks: dict[str, bool] = field(default_factory=dict)
    success: bool = False
    outcome: str = "failed"
    end_reason: str | None = None
    metrics: dict[str, float] = field(default_factory=dict)


class ControlLoop:
    """Runs one task scene under one action map at a fixed rate.

    Args:
        scene: The compiled task scene (the loop owns it from now on).
        action_map: The map turning axes into joint velocities; None for script-only use, in which
            case :meth:`tick` must be given ``joint_velocity``.
        config: Timing and safety settings.
        seed: Seeds the first episode and, through it, every later reset.
    """

    def __init__(
        self,
        scene: Scene,
        action_map: ActionMap | None,
        *,
        config: LoopConfig | None = None,
        seed: int = 0,
    ) -> None:
        self.scene = scene
        self.config = config or LoopConfig()
        self.action_map = action_map
        robot = scene.robot
        if action_map is not None and action_map.state_dim != robot.n_joints:
            raise ConfigError(
                f"action map {action_map.name!r} has state_dim {action_map.state_dim} but robot "
                f"{robot.name!r} has {robot.n_joints} joints"
            )
        self.model, self.data = scene.model, scene.data
        self.model.opt.timestep = self.config.tick_s / self.config.substeps
        self.tick_s = self.config.tick_s
        self.time_limit_s = self.config.time_limit_s or scene.task.time_limit_s
        self.n_modes = action_map.n_modes if action_map is not None else 1

        self._qadr = scene.handles.arm_qpos_adr
        self._dadr = scene.handles.arm_dof_adr
        self._arm_act = _as_slice(scene.arm_actuator_ids)
        self._grip_act = scene.gripper_actuator_id
        self._vlim = robot.velocity_limit
        self._neg_vlim = -robot.velocity_limit
        self._zeros = np.zeros(robot.n_joints)
        # Slices instead of index arrays where the addresses are contiguous (they always are for a
        # serial arm attached first); fancy indexing allocates on every tick.
        self._qslice = _as_slice(self._qadr)
        self._dslice = _as_slice(self._dadr)
        self._lo, self._hi = self.config.position_bounds(robot)
        self._n = robot.n_joints

        self.log = TickLog(scene)
        self.events: list[Event] = []
        self._reset_rng = np.random.default_rng(seed)
        self.episode_seed = seed
        self.status = LoopStatus()
        self._prev = NEUTRAL  # the previous command, for button edges (kept across resets)
        self._tick_in_trial = 0
        self._begin_episode(seed)

    # ---------------------------------------------------------------------------------------------
    # Episode and trial control.

    def _begin_episode(self, seed: int) -> None:
        self.scene.reset(seed)
        self.episode_seed = seed
        self.q_target = self.data.qpos[self._qadr].copy()
        self.mode = 0
        if self.action_map is not None:
            self.action_map.reset()

    def reset_episode(self, *, voluntary: bool = True, reason: str = "") -> None:
        """Reset the scene to a fresh seeded episode; the trial (and its clock) goes on."""
        seed = int(self._reset_rng.integers(0, 2**31 - 1))
        if self.status.trial_active:
            kind = "reset_voluntary" if voluntary else "reset_involuntary"
            self.events.append(Event(self.status.trial_time_s, kind, reason))
        mode = self.mode
        self._begin_episode(seed)
        self.mode = mode if self.status.trial_active else 0

    def start_trial(self) -> None:
        """Begin a trial: clear the log and events, start the clock."""
        if self.status.trial_active:
            return
        self.log.clear()
        self.events = []
        self.status = LoopStatus(
            trial_active=True,
            time_left_s=self.time_limit_s,
            mode=self.mode,
            subtasks={name: False for name in self.scene.task.subtask_names},
        )
        self._tick_in_trial = 0
        self.events.append(Event(0.0, "trial_start", ""))

    def end_trial(self, reason: str) -> None:
        """End the running trial with ``reason`` (success, timeout, participant, aborted)."""
        if not self.status.trial_active:
            return
        self.status.trial_active = False
        self.status.end_reason = reason
        self.events.append(Event(self.status.trial_time_s, "trial_end", reason))

    # ---------------------------------------------------------------------------------------------
    # The tick.

    def tick(self, command: Command = NEUTRAL, joint_velocity: np.ndarray | None = None) -> LoopStatus:
        """Advance one tick. ``joint_velocity`` (n,) in [rad/s], if given, replaces the map's output."""
        status = self.status
        prev = self._prev
        self._prev = command
        # Buttons act on their rising edge. The start button is not the loop's: trials start and
        # end through start_trial/end_trial (the live session's, pressed by the web's input pump).
        if command.reset and not prev.reset:
            self.reset_episode(voluntary=True)
        # The mode button works only during a trial: before Start the arm cannot move, so a mode
        # chosen then would be one the participant never saw act.
        if command.mode and not prev.mode and self.n_modes > 1 and status.trial_active:
            self.mode = (self.mode + 1) % self.n_modes
            status.mode = self.mode
            self.events.append(Event(status.trial_time_s, "mode_switch", str(self.mode)))

        active = status.trial_active
        q = self.q_target
        if not active:
            velocity = self._zeros
        elif joint_velocity is not None:
            velocity = np.asarray(joint_velocity, dtype=float)
            if velocity.shape != (self._n,) or not math.isfinite(float(velocity @ velocity)):
                raise InvalidInputError(
                    f"joint_velocity must be {self._n} finite numbers, got {velocity!r}"
                )
        else:
            velocity = self.action_map.velocity(q, command.clipped_axes(), self.mode)
            if not math.isfinite(float(velocity @ velocity)):
                # A map that produces NaN or inf must never move the arm.
                velocity = self._zeros

        # Velocity limits, then the position-limit margin, then the anti-windup bound. The small
        # arrays make np.clip's overhead dominate, hence minimum/maximum in place.
        target = np.minimum(velocity, self._vlim)
        np.maximum(target, self._neg_vlim, out=target)
        target *= self.tick_s
        target += q
        np.minimum(target, self._hi, out=target)
        np.maximum(target, self._lo, out=target)
        data = self.data
        measured = data.qpos[self._qslice]
        err = self.config.max_tracking_error
        np.minimum(target, measured + err, out=target)
        np.maximum(target, measured - err, out=target)
        velocity = (target - q) * self.config.rate_hz
        self.q_target = target
        data.ctrl[self._arm_act] = target
        grip = command.gripper if active else 0.0
        data.ctrl[self._grip_act] = self.scene.robot.gripper_ctrl(grip)

        mujoco.mj_step(self.model, data, self.config.substeps)

        if not active:
            return status
        self._tick_in_trial += 1
        status.trial_time_s = self._tick_in_trial * self.tick_s
        status.time_left_s = max(0.0, self.time_limit_s - status.trial_time_s)
        self._record(command, velocity)
        if self._tick_in_trial % self.config.evaluate_every == 0:
            self._evaluate()
        if status.trial_active and status.trial_time_s >= self.time_limit_s - 1e-9:
            self.end_trial("timeout")
        return status

    def _record(self, command: Command, velocity: np.ndarray) -> None:
        data, log = self.data, self.log
        row = log.next_row()
        axes = command.axes
        row[0:8] = (
            self.status.trial_time_s,
            axes[0],
            axes[1],
            command.gripper,
            command.mode,
            command.reset,
            command.start,
            self.mode,
        )
        row[log.qpos_cols] = data.qpos
        row[log.qvel_cols] = data.qvel
        row[log.cmd_cols] = velocity

    def _evaluate(self) -> None:
        status = self.status
        result = self.scene.task.evaluate(self.data)
        for name, done in result.subtasks.items():
            if done and not status.subtasks.get(name, False):
                status.subtasks[name] = True
                self.events.append(Event(status.trial_time_s, "subtask", name))
        status.metrics = dict(result.metrics)
        status.outcome = result.outcome
        if result.success:
            status.success = True
            self.end_trial("success")
        elif result.involuntary_reset:
            self.reset_episode(voluntary=False, reason=result.involuntary_reset)

    def ticks(self) -> dict[str, np.ndarray]:
        return self.log.as_dict()


def _as_slice(indices: np.ndarray) -> slice | np.ndarray:
    """``indices`` as a slice when they are consecutive, else unchanged."""
    indices = np.asarray(indices)
    if len(indices) and np.array_equal(indices, np.arange(indices[0], indices[0] + len(indices))):
        return slice(int(indices[0]), int(indices[0]) + len(indices))
    return indices
