"""A seeded model of a participant who drives the same inputs a person does.

The participant works through the task's subgoals (the waypoints of its expert plan: approach,
grasp, carry, pour, place). It cannot command the end effector directly: like a person learning
what the stick does, it *probes the action map* at the current state. Every decision it

1. estimates, for each mode, the local effect of the two axes by probing ``f(x, ±e_i, mode)`` and
   pushing the joint velocities through the arm's Jacobian;
2. solves for the stick deflection (within the unit disc) whose motion best reduces the pose error
   to the current subgoal, then checks that candidate and a ring of others against the map itself
   with a one-step look-ahead of the forward kinematics;
3. switches mode when another mode would advance the subgoal clearly more than the current one
   (how clearly is its ``switch_reluctance``), one button press at a time, as a person must;
4. closes or opens the gripper as the subgoal asks, and presses reset when it has made no progress
   for ``stuck_after_s``.

Its skill is set by :class:`ParticipantSkill`: reaction delay, input noise, input (decision) rate and
willingness to switch modes. Everything random comes from its seeded generator.

What the participant sees is a :class:`TrialWorld`: :class:`LoopWorld` for a loop it drives in the
same process (the headless pilot and the screen), or the realtime pilot's view of a session on a
running server, built from the status messages of the participant's input websocket
(:class:`server.pilot.realtime.RemoteWorld`).
"""

from __future__ import annotations

import copy
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from models.base import ActionMap
from server.control.loop import Command, ControlLoop
from server.sim.kinematics import RobotKinematics
from server.sim.servo import rotation_error
from server.sim.tasks.base import Waypoint

# Metres of position error that one radian of orientation error counts as: little while the
# gripper is far from the subgoal, more once it is close, so that (like a person) the participant
# lines the gripper up once it is near, even where that costs a little position on a coupled arm.
ROTATION_WEIGHT_FAR_M = 0.15
ROTATION_WEIGHT_NEAR_M = 0.6
NEAR_M = 0.04
#: A subgoal's orientation counts as reached within this angle, in [rad].
ROTATION_REACHED_RAD = 0.1


@dataclass(frozen=True)
class ParticipantSkill:
    """How skilled the simulated participant is.

    Attributes:
        reaction_delay_s: Delay between deciding on an input and it reaching the stick, in [s].
        input_noise: Std of the noise on each axis (stick units, before clipping to [-1, 1]).
        input_rate_hz: Decisions per second; the stick is held between decisions.
        switch_reluctance: The participant leaves its mode only when the mode gives less than
            ``1 - switch_reluctance`` of the progress the best mode would; 0 switches eagerly, values
            near 1 hardly ever.
        stuck_after_s: Press reset after this long without progress on a subgoal, in [s].
        lookahead_s: Horizon of the participant's one-step prediction, in [s].
        approach_s: Time in which the participant means to close the remaining error, in [s];
            it sets how far the stick is pushed near a target.
        min_dwell_s: Once in a mode, stay at least this long unless it does nothing for the
            subgoal, in [s]; people do not flick between modes.
        max_resets: Give up resetting after this many (and let the time run out).
    """

    reaction_delay_s: float = 0.15
    input_noise: float = 0.05
    input_rate_hz: float = 10.0
    switch_reluctance: float = 0.5
    stuck_after_s: float = 12.0
    lookahead_s: float = 0.1
    approach_s: float = 0.6
    min_dwell_s: float = 1.0
    max_resets: int = 3


class TrialWorld(Protocol):
    """What a simulated participant perceives of the trial it drives, and the map it probes.

    Attributes:
        action_map: The map that turns its stick into joint velocities (it probes it).
        robot_name: The arm, for the participant's own forward kinematics.
        rate_hz: How often :meth:`SimulatedParticipant.command` is called, in [Hz].
        q_limits: The joint positions the loop keeps the arm within, (lower, upper) in [rad]; the
            arm visibly stops there, so the participant expects no motion beyond them.
        velocity_limit: The joint speeds the loop clips to, in [rad/s].
    """

    action_map: ActionMap
    robot_name: str
    rate_hz: float
    q_limits: tuple[np.ndarray, np.ndarray]
    velocity_limit: np.ndarray

    @property
    def trial_active(self) -> bool: ...

    @property
    def trial_time_s(self) -> float: ...

    @property
    def mode(self) -> int:
        """The map mode the participant believes it is in."""
        ...

    @property
    def episode_seed(self) -> int:
        """Changes with every reset of the scene (a new episode needs a new plan)."""
        ...

    def q_target(self) -> np.ndarray:
        """The arm's target joint positions in [rad] (the state the map acts on)."""
        ...

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The end effector's position in [m] and rotation matrix, as the participant sees them."""
        ...

    def plan(self, rng: np.random.Generator) -> list[Waypoint]:
        """The task's subgoals for the current episode, from the scene as the episode began."""
        ...

    def note_mode_press(self) -> None:
        """The participant pressed the mode button (a world with delayed observations uses it)."""
        ...

    def probe_map(self) -> ActionMap:
        """The map for this decision's probes: one whose state the probing may change freely
        (a map with history, such as DPC's sign guard, must not see the probes on its real ticks)."""
        ...


class LoopWorld:
    """A :class:`TrialWorld` on a :class:`ControlLoop` in the same process: perfect observation."""

    def __init__(self, loop: ControlLoop) -> None:
        if loop.action_map is None:
            raise ValueError("a simulated participant needs a loop with an action map")
        self.loop = loop
        self.action_map = loop.action_map
        self.robot_name = loop.scene.robot_name
        self.rate_hz = loop.config.rate_hz
        self.q_limits = loop.config.position_bounds(loop.scene.robot)
        self.velocity_limit = loop.scene.robot.velocity_limit
        self._ee = loop.scene.handles.ee_site_id

    @property
    def trial_active(self) -> bool:
        return self.loop.status.trial_active

    @property
    def trial_time_s(self) -> float:
        return self.loop.status.trial_time_s

    @property
    def mode(self) -> int:
        return self.loop.mode

    @property
    def episode_seed(self) -> int:
        return self.loop.episode_seed

    def q_target(self) -> np.ndarray:
        return self.loop.q_target.copy()

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        data = self.loop.scene.data
        return data.site_xpos[self._ee].copy(), data.site_xmat[self._ee].reshape(3, 3).copy()

    def plan(self, rng: np.random.Generator) -> list[Waypoint]:
        return list(self.loop.scene.task.expert_plan(self.loop.scene.data, rng))

    def note_mode_press(self) -> None:
        pass

    def probe_map(self) -> ActionMap:
        # A map with history is copied as it stands: the probes see the state the next tick will
        # see, and the loop's map never sees the probes. A stateless map is probed as it is.
        action_map = self.loop.action_map
        return copy.deepcopy(action_map) if action_map.has_history else action_map


@dataclass
class _Subgoal:
    waypoint: Waypoint
    rotation: np.ndarray | None
    held_ticks: int = 0


@dataclass
class ParticipantLog:
    """What the participant did, for reports and tests."""

    mode_presses: int = 0
    resets: int = 0
    subgoals_reached: int = 0
    decisions: int = 0
    events: list[str] = field(default_factory=list)


class SimulatedParticipant:
    """Produces the :class:`Command` input for a trial, one per tick, from what it perceives.

    Args:
        world: What it drives: a :class:`ControlLoop` (wrapped in a :class:`LoopWorld`) or any
            :class:`TrialWorld`.
        seed: Seeds the participant's noise.
        skill: Skill parameters.
    """

    def __init__(self, world: ControlLoop | TrialWorld, *, seed: int, skill: ParticipantSkill | None = None) -> None:
        if isinstance(world, ControlLoop):
            world = LoopWorld(world)
        self.world = world
        self.map: ActionMap = world.action_map
        self.skill = skill or ParticipantSkill()
        self.rng = np.random.default_rng([seed, 7])
        self.kinematics = RobotKinematics(world.robot_name)
        self.log = ParticipantLog()
        self.tick_s = 1.0 / world.rate_hz
        self._decide_every = max(1, int(round(world.rate_hz / self.skill.input_rate_hz)))
        delay_ticks = int(round(self.skill.reaction_delay_s * world.rate_hz))
        self._pipeline: deque[Command] = deque([Command()] * delay_ticks)
        self._ticks = 0
        self._axes = (0.0, 0.0)
        self._gripper = 0.0
        self._press_mode = False
        self._press_reset = False
        self._target_mode: int | None = None
        self._last_pressed = False
        self._mode_since = 0
        self._best_error = np.inf
        self._since_progress = 0
        self._plan: list[_Subgoal] = []
        self._episode_seed = None

    # ---- plan ------------------------------------------------------------------------------------

    def _replan(self) -> None:
        seed = self.world.episode_seed
        self._plan = [
            _Subgoal(w, None if w.rotation is None else np.asarray(w.rotation, dtype=float))
            for w in self.world.plan(np.random.default_rng([seed, 3]))
        ]
        self._episode_seed = seed
        self._best_error = np.inf
        self._since_progress = 0

    def _rotation_weight(self, position: np.ndarray, goal: _Subgoal) -> float:
        far = float(np.linalg.norm(np.asarray(goal.waypoint.position) - position)) > NEAR_M
        return ROTATION_WEIGHT_FAR_M if far else ROTATION_WEIGHT_NEAR_M

    def _pose_error(
        self, position: np.ndarray, rotation: np.ndarray, goal: _Subgoal, weight: float | None = None
    ) -> float:
        error = float(np.linalg.norm(np.asarray(goal.waypoint.position) - position))
        if goal.rotation is not None:
            weight = self._rotation_weight(position, goal) if weight is None else weight
            error += weight * float(np.linalg.norm(rotation_error(rotation, goal.rotation)))
        return error

    # ---- the stick -------------------------------------------------------------------------------

    def _predict(self, q: np.ndarray, action: np.ndarray, mode: int) -> np.ndarray:
        """Where ``action`` in ``mode`` takes the arm in ``lookahead_s``: the map's joint velocities,
        stopped as the loop stops them, at the speed limits and short of the joint limits."""
        velocity = np.clip(self.map.velocity(q, action, mode), -self.world.velocity_limit, self.world.velocity_limit)
        lower, upper = self.world.q_limits
        return np.clip(q + self.skill.lookahead_s * velocity, lower, upper)

    def _score(
        self, q: np.ndarray, action: np.ndarray, mode: int, goal: _Subgoal, now: float, weight: float
    ) -> float:
        """Predicted reduction of the pose error after ``lookahead_s`` of ``action`` in ``mode``."""
        position, rotation = self.kinematics.ee_pose(self._predict(q, action, mode))
        return now - self._pose_error(position, rotation, goal, weight)

    def _best_action(self, q: np.ndarray, mode: int, goal: _Subgoal) -> tuple[np.ndarray, float]:
        """The stick deflection that best advances ``goal`` in ``mode``, and its predicted gain."""
        # Local linear model of the map around zero input, through the Jacobian: twist = G a.
        jacobian = self.kinematics.ee_jacobian(q)  # (6, n)
        columns = []
        for axis in range(2):
            unit = np.zeros(2)
            unit[axis] = 1.0
            columns.append(
                0.5 * (self.map.velocity(q, unit, mode) - self.map.velocity(q, -unit, mode))
            )
        gain = jacobian @ np.stack(columns, axis=1)  # (6, 2)
        position, rotation = self.kinematics.ee_pose(q)
        weight = self._rotation_weight(position, goal)
        now = self._pose_error(position, rotation, goal, weight)
        desired = np.zeros(6)
        desired[:3] = np.asarray(goal.waypoint.position) - position
        if goal.rotation is not None:
            desired[3:] = weight * rotation_error(rotation, goal.rotation)
            gain = gain.copy()
            gain[3:] *= weight
        else:
            gain = gain[:3]
            desired = desired[:3]
        # A person slows down near the target: the deflection asked for closes the error in
        # ``approach_s``, and no candidate pushes the stick further than that deflection warrants.
        candidates = []
        solution, *_ = np.linalg.lstsq(gain, desired / self.skill.approach_s, rcond=None)
        norm = float(np.linalg.norm(solution))
        if not np.isfinite(norm):
            norm = 0.0
        if norm > 1e-9:
            candidates.append(solution / max(1.0, norm))
        radius = min(1.0, max(norm, 0.15))
        for angle in np.linspace(0.0, 2 * np.pi, 8, endpoint=False):
            candidates.append(radius * np.array([np.cos(angle), np.sin(angle)]))
        scores = [self._score(q, a, mode, goal, now, weight) for a in candidates]
        best = int(np.argmax(scores))
        return candidates[best], float(scores[best])

    def _decide(self) -> None:
        world = self.world
        tick_s = self.tick_s
        if self._episode_seed != world.episode_seed or not self._plan:
            self._replan()
        self._press_mode = False
        self._press_reset = False
        if not self._plan:
            self._axes = (0.0, 0.0)
            return
        goal = self._plan[0]
        self._gripper = float(goal.waypoint.gripper)
        position, rotation = world.ee_pose()
        now = self._pose_error(position, rotation, goal)
        reached = float(np.linalg.norm(np.asarray(goal.waypoint.position) - position)) <= max(
            goal.waypoint.tolerance_m, 0.012
        ) and (goal.rotation is None or np.linalg.norm(rotation_error(rotation, goal.rotation)) < ROTATION_REACHED_RAD)
        if reached:
            goal.held_ticks += self._decide_every
            self._axes = (0.0, 0.0)
            if goal.held_ticks * tick_s >= max(goal.waypoint.hold_s, 0.3):
                self._plan.pop(0)
                self.log.subgoals_reached += 1
                self._best_error = np.inf
                self._since_progress = 0
            return

        # Progress bookkeeping: reset when stuck on one subgoal for too long.
        if now < self._best_error - 0.005:
            self._best_error = now
            self._since_progress = 0
        else:
            self._since_progress += self._decide_every
        if (
            self._since_progress * tick_s > self.skill.stuck_after_s
            and self.log.resets < self.skill.max_resets
        ):
            self._press_reset = True
            self.log.resets += 1
            self.log.events.append(f"reset at {world.trial_time_s:.1f}s")
            self._since_progress = 0
            self._axes = (0.0, 0.0)
            return

        q = world.q_target()
        mode = world.mode
        self.map = world.probe_map()
        if self._target_mode is not None and self._target_mode != mode:
            # Still pressing through the modes towards the one chosen; release between presses.
            self._press_mode = not self._last_pressed
            self._last_pressed = self._press_mode
            if self._press_mode:
                self.log.mode_presses += 1
                world.note_mode_press()
            self._axes = (0.0, 0.0)
            return
        if self._target_mode is not None:
            self._mode_since = self._ticks  # arrived in the chosen mode
        self._target_mode = None
        self._last_pressed = False
        options = {mode: self._best_action(q, mode, goal)}
        if self.map.n_modes > 1:
            for other in range(self.map.n_modes):
                if other != mode:
                    options[other] = self._best_action(q, other, goal)
            best_mode = max(options, key=lambda m: options[m][1])
            best_gain = options[best_mode][1]
            current_gain = options[mode][1]
            dwelt = (self._ticks - self._mode_since) * tick_s >= self.skill.min_dwell_s
            useless = current_gain <= 1e-4
            if (
                best_gain > 1e-4
                and (dwelt or useless)
                and current_gain < (1.0 - self.skill.switch_reluctance) * best_gain
            ):
                self._target_mode = best_mode
                self._press_mode = True
                self._last_pressed = True
                self.log.mode_presses += 1
                world.note_mode_press()
                self._axes = (0.0, 0.0)
                return
        action = options[mode][0]
        noisy = action + self.rng.normal(0.0, self.skill.input_noise, 2)
        self._axes = (float(np.clip(noisy[0], -1.0, 1.0)), float(np.clip(noisy[1], -1.0, 1.0)))
        self.log.decisions += 1

    def command(self) -> Command:
        """This tick's input (call once per tick, before the loop ticks)."""
        if self._ticks % self._decide_every == 0 and self.world.trial_active:
            self._decide()
            # A press lasts one decision period: held on this tick, released on the next ones.
            fresh = Command(
                axes=self._axes, gripper=self._gripper, mode=self._press_mode, reset=self._press_reset
            )
        else:
            fresh = Command(axes=self._axes, gripper=self._gripper)
        self._ticks += 1
        self._pipeline.append(fresh)
        return self._pipeline.popleft()


@dataclass
class TrialOutcome:
    """The result of one simulated trial."""

    success: bool
    outcome: str
    duration_s: float
    mode_switches: int
    resets_voluntary: int
    resets_involuntary: int
    end_reason: str
    loop: ControlLoop


def run_simulated_trial(
    loop: ControlLoop, *, seed: int, skill: ParticipantSkill | None = None
) -> TrialOutcome:
    """Run one trial with a fresh simulated participant until success or the time limit."""
    participant = SimulatedParticipant(loop, seed=seed, skill=skill)
    loop.start_trial()
    limit_ticks = int(round(loop.time_limit_s * loop.config.rate_hz)) + 1
    for _ in range(limit_ticks):
        loop.tick(participant.command())
        if not loop.status.trial_active:
            break
    kinds = [e.kind for e in loop.events]
    return TrialOutcome(
        success=bool(loop.status.success),
        outcome=loop.status.outcome,
        duration_s=loop.status.trial_time_s,
        mode_switches=kinds.count("mode_switch"),
        resets_voluntary=kinds.count("reset_voluntary"),
        resets_involuntary=kinds.count("reset_involuntary"),
        end_reason=loop.status.end_reason or "",
        loop=loop,
    )
