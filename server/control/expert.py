"""The scripted expert: follows a task's end-effector waypoints through differential IK, in the
same control loop a participant uses, with seeded noise. It produces the demonstrations that
learned maps are trained on (kinesthetic teaching needs a real arm).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from server.control.loop import Command, ControlLoop, LoopConfig
from server.sim.demos import Episode
from server.sim.ik import DifferentialIK
from server.sim.scene import Scene
from server.sim.servo import ExpertConfig, rotation_error, waypoint_twist
from server.sim.tasks.base import Waypoint

__all__ = ["ExpertConfig", "ExpertResult", "run_expert_episode"]


@dataclass
class ExpertResult:
    """One expert episode: the demonstration, whether the task succeeded, and why it stopped."""

    episode: Episode
    success: bool
    end_reason: str
    loop: ControlLoop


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
        _follow(
            waypoint,
            target_pos,
            target_rot,
            config=config,
            tick_s=loop.tick_s,
            site_xpos=data.site_xpos[ee],
            site_xmat=data.site_xmat[ee],
            step=step,
            interrupted=interrupted,
        )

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


def _follow(
    waypoint: Waypoint,
    target_position: np.ndarray,
    target_rotation: np.ndarray,
    *,
    config: ExpertConfig,
    tick_s: float,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    step: Callable[[np.ndarray], None],
    interrupted: Callable[[], bool],
) -> None:
    """Drive the end effector to one waypoint, then hold it there for ``hold_s``.

    Args:
        waypoint: The waypoint (its speed cap, tolerance and hold).
        target_position: Where the end effector goes, (3,) in [m] (the waypoint's, perturbed).
        target_rotation: Its orientation there, (3, 3).
        config: The expert's gains and timeout.
        tick_s: The loop's tick, in [s].
        site_xpos: Live view (3,) of the end-effector site's position in the scene's data [m].
        site_xmat: Live view (9,) of its rotation matrix; both views update as ``step`` ticks.
        step: Ticks the loop once under a commanded twist (6,).
        interrupted: Whether the trial has ended or the episode was reset.
    """
    max_ticks = int(config.waypoint_timeout_s / tick_s)
    hold_ticks = int(round(waypoint.hold_s / tick_s))
    rotation = site_xmat.reshape(3, 3)  # a view: read again after each tick
    held = 0
    for _ in range(max_ticks):
        if interrupted():
            return
        distance = float(np.linalg.norm(target_position - site_xpos))
        step(
            waypoint_twist(
                site_xpos, rotation, target_position, target_rotation, max_speed=waypoint.max_speed, config=config
            )
        )
        aligned = waypoint.rotation is None or np.linalg.norm(rotation_error(rotation, target_rotation)) < 0.05
        if distance <= waypoint.tolerance_m and aligned:
            held += 1
            if held > hold_ticks:
                return
