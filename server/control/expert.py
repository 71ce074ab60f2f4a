"""The scripted expert: follows a task's end-effector waypoints through differential IK, in the
same control loop a participant uses, with seeded noise. It produces the demonstrations that
learned maps are trained on (kinesthetic teaching needs a real arm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from server.control.ik import DifferentialIK
from server.control.loop import Command, ControlLoop, LoopConfig
from server.sim.demos import Episode
from server.sim.scene import Scene
from server.sim.tasks.base import Waypoint


@dataclass(frozen=True)
class ExpertConfig:
    """Gains and noise of the scripted expert.

    Attributes:
        position_gain: Proportional gain on position error, in [1/s].
        rotation_gain: Proportional gain on orientation error, in [1/s].
        max_angular_speed: Cap on the commanded angular speed, in [rad/s].
        velocity_noise: Std of the noise added to the commanded linear velocity, in [m/s]
            (a tenth of it, in [rad/s], on the angular part).
        waypoint_noise_m: Std of the perturbation of each waypoint position, in [m].
        waypoint_timeout_s: Give up on a waypoint after this long, in [s].
        settle_s: After the last waypoint, keep ticking this long for the task to register success.
    """

    position_gain: float = 3.0
    rotation_gain: float = 3.0
    max_angular_speed: float = 1.0
    velocity_noise: float = 0.01
    waypoint_noise_m: float = 0.002
    waypoint_timeout_s: float = 10.0
    settle_s: float = 1.5


@dataclass
class ExpertResult:
    """One expert episode: the demonstration, whether the task succeeded, and why it stopped."""

    episode: Episode
    success: bool
    end_reason: str
    loop: ControlLoop


def rotation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-frame rotation vector (3,) that turns ``current`` (3, 3) towards ``target`` (3, 3)."""
    # Small-angle form of log(target currentᵀ): 0.5 Σ_i current[:, i] × target[:, i].
    return 0.5 * (
        np.cross(current[:, 0], target[:, 0])
        + np.cross(current[:, 1], target[:, 1])
        + np.cross(current[:, 2], target[:, 2])
    )


def run_expert_episode(
    task: str,
    robot: str | None = None,
    *,
    seed: int,
    config: ExpertConfig | None = None,
    loop_config: LoopConfig | None = None,
    scene: Scene | None = None,
) -> ExpertResult:
    """Run one seeded expert episode and return its demonstration.

    Args:
        task: Registered task name.
        robot: Registered robot name, default the task's.
        seed: Seeds the scene reset and the expert's noise.
        config: Expert gains and noise.
        loop_config: Loop timing; the default 100 Hz loop when None.
        scene: An already built scene for ``task``/``robot`` to reuse (it is reset).
    """
    config = config or ExpertConfig()
    scene = scene or Scene(task, robot)
    loop = ControlLoop(scene, None, config=loop_config, seed=seed)
    ik = DifferentialIK(scene.robot_name)
    rng = np.random.default_rng([seed, 1])
    data = scene.data
    ee = scene.handles.ee_site_id
    plan = scene.task.expert_plan(data, rng)

    states, velocities, grippers, positions, times = [], [], [], [], []
    loop.start_trial()
    gripper = 0.0

    def step(twist: np.ndarray) -> None:
        x = loop.q_target.copy()
        noise = rng.normal(0.0, config.velocity_noise, 6)
        noise[3:] *= 0.1
        qdot = ik.solve(x, twist + noise)
        loop.tick(Command(gripper=gripper), joint_velocity=qdot)
        states.append(x)
        velocities.append((loop.q_target - x) / loop.tick_s)
        grippers.append(gripper)
        positions.append(data.site_xpos[ee].copy())
        times.append(loop.status.trial_time_s)

    def interrupted() -> bool:
        return not loop.status.trial_active or any(e.kind == "reset_involuntary" for e in loop.events)

    for waypoint in plan:
        if interrupted():
            break
        gripper = float(waypoint.gripper)
        target_pos = np.asarray(waypoint.position, dtype=float) + rng.normal(0, config.waypoint_noise_m, 3)
        target_rot = (
            np.asarray(waypoint.rotation, dtype=float)
            if waypoint.rotation is not None
            else data.site_xmat[ee].reshape(3, 3).copy()
        )
        _follow(loop, waypoint, target_pos, target_rot, config, step, interrupted, data, ee)

    settle_ticks = int(config.settle_s / loop.tick_s)
    for _ in range(settle_ticks):
        if interrupted():
            break
        step(np.zeros(6))

    success = bool(loop.status.success)
    end_reason = loop.status.end_reason or ("interrupted" if interrupted() else "plan_finished")
    if any(e.kind == "reset_involuntary" for e in loop.events):
        success, end_reason = False, "involuntary_reset"
    episode = Episode(
        t=np.asarray(times),
        q=np.asarray(states).reshape(-1, scene.robot.n_joints),
        qdot=np.asarray(velocities).reshape(-1, scene.robot.n_joints),
        gripper=np.asarray(grippers),
        ee_pos=np.asarray(positions).reshape(-1, 3),
        seed=seed,
        success=success,
    )
    return ExpertResult(episode=episode, success=success, end_reason=end_reason, loop=loop)


def _follow(loop, waypoint: Waypoint, target_pos, target_rot, config, step, interrupted, data, ee) -> None:
    """Drive the end effector to one waypoint, then hold it there for ``hold_s``."""
    max_ticks = int(config.waypoint_timeout_s / loop.tick_s)
    hold_ticks = int(round(waypoint.hold_s / loop.tick_s))
    held = 0
    for _ in range(max_ticks):
        if interrupted():
            return
        position = data.site_xpos[ee]
        rotation = data.site_xmat[ee].reshape(3, 3)
        error = target_pos - position
        distance = float(np.linalg.norm(error))
        linear = config.position_gain * error
        speed = float(np.linalg.norm(linear))
        if speed > waypoint.max_speed:
            linear *= waypoint.max_speed / speed
        angular = config.rotation_gain * rotation_error(rotation, target_rot)
        angular_speed = float(np.linalg.norm(angular))
        if angular_speed > config.max_angular_speed:
            angular *= config.max_angular_speed / angular_speed
        step(np.concatenate([linear, angular]))
        aligned = waypoint.rotation is None or np.linalg.norm(rotation_error(rotation, target_rot)) < 0.05
        if distance <= waypoint.tolerance_m and aligned:
            held += 1
            if held > hold_ticks:
                return
