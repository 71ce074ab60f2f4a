"""The scripted expert's servo law: the twist that drives the end effector towards a waypoint.

One home for the law that both the scripted expert (:mod:`server.control.expert`, in the physics
loop) and the tasks' kinematic rehearsal (:func:`server.sim.tasks._containers.rehearse`, without
physics) follow, so that a rehearsed plan is the plan the expert carries out. It sits on the
simulation floor, beside the kinematics and the IK, because the tasks use it: nothing here
imports the control loop or a task.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: How far inside its position limits the control loop keeps each joint, in [rad]
#: (:attr:`server.control.loop.LoopConfig.limit_margin` defaults to it; the rehearsal uses it too).
JOINT_LIMIT_MARGIN_RAD = 0.05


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


def rotation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-frame rotation vector (3,) that turns ``current`` (3, 3) towards ``target`` (3, 3)."""
    # Small-angle form of log(target currentᵀ): 0.5 Σ_i current[:, i] × target[:, i]. The cross
    # products are written out (the same products and differences np.cross forms, summed over i in
    # the same order): np.cross on 3-vectors costs ~30 µs of axis handling a call, and this runs
    # for every candidate action of the simulated participant, where it was half the trial's time.
    a, b = current, target
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    z = a[0] * b[1] - a[1] * b[0]
    return 0.5 * np.array([x[0] + x[1] + x[2], y[0] + y[1] + y[2], z[0] + z[1] + z[2]])


def rotation_angle(start: np.ndarray, end: np.ndarray) -> float:
    """Angle [rad] of the rotation from ``start`` to ``end`` (both (3, 3))."""
    return float(np.arccos(np.clip((np.trace(end @ start.T) - 1.0) / 2.0, -1.0, 1.0)))


def waypoint_twist(
    position: np.ndarray,
    rotation: np.ndarray,
    target_position: np.ndarray,
    target_rotation: np.ndarray,
    *,
    max_speed: float,
    config: ExpertConfig,
) -> np.ndarray:
    """World-frame twist (v, ω), shape (6,), in [m/s] and [rad/s], from the end-effector pose
    (``position`` (3,) [m], ``rotation`` (3, 3)) towards the target pose.

    Proportional on the position and orientation errors (``config.position_gain`` and
    ``config.rotation_gain``); the linear speed is capped at ``max_speed`` [m/s] (the waypoint's)
    and the angular speed at ``config.max_angular_speed`` [rad/s], each by scaling, so the
    direction is kept.
    """
    linear = config.position_gain * (np.asarray(target_position, dtype=float) - position)
    speed = float(np.linalg.norm(linear))
    if speed > max_speed:
        linear *= max_speed / speed
    angular = config.rotation_gain * rotation_error(rotation, target_rotation)
    angular_speed = float(np.linalg.norm(angular))
    if angular_speed > config.max_angular_speed:
        angular *= config.max_angular_speed / angular_speed
    return np.concatenate([linear, angular])
