"""Differential inverse kinematics: a weighted damped least-squares step over MuJoCo's Jacobian.

``q_dot = W Jᵀ (J W Jᵀ + λ² I)⁻¹ ξ`` for a world-frame twist ξ = (v, ω), shape (6,).

W is diagonal and depends on the state only: a joint within ``limit_zone`` of either position limit
gets a weight that falls linearly towards ``min_weight``, so the solution leans on the other joints
before the loop's limit clipping would distort the motion. Because W and J depend on q alone, the
step is linear in ξ: zero twist gives zero velocity and -ξ gives -q_dot, which is what lets
Cartesian mode switching claim zero drift and oddness.

This was chosen over mink's QP on measured cost, with the same behaviour at the limits. On the
Panda at its home pose, one step here took 35-70 µs against 470 µs for ``mink.solve_ik`` (DAQP,
``ConfigurationLimit``) in the same run; driving +x at 0.15 m/s for 6 s into the workspace
boundary, both moved the gripper 0.359 m, drifted the same 0.147 m in z as the arm stretched out,
and kept every joint 0.40 rad from its limits. The tick budget is shared with the physics, so the
cheaper step wins.
"""

from __future__ import annotations

import numpy as np

from server.sim.kinematics import RobotKinematics


class DifferentialIK:
    """Damped least-squares twist-to-joint-velocity solver for one robot.

    Args:
        robot: Registered robot name.
        damping: λ, in the twist's units; larger is smoother near singularities and less exact.
        limit_zone: Distance from a joint limit, in [rad], where that joint's weight starts to fall.
        min_weight: Weight of a joint at its limit (kept above zero so it can move back out).
    """

    def __init__(
        self,
        robot: str,
        *,
        damping: float = 0.05,
        limit_zone: float = 0.25,
        min_weight: float = 0.05,
    ) -> None:
        self.kinematics = RobotKinematics(robot)
        info = self.kinematics.info
        self.q_lower, self.q_upper = info.q_lower, info.q_upper
        self.damping_sq = damping**2
        self.limit_zone = limit_zone
        self.min_weight = min_weight
        self._eye6 = np.eye(6)

    @property
    def n(self) -> int:
        return self.kinematics.n

    def weights(self, q: np.ndarray) -> np.ndarray:
        """Per-joint weights in [min_weight, 1], shape (n,)."""
        distance = np.minimum(q - self.q_lower, self.q_upper - q)
        distance /= self.limit_zone
        np.maximum(distance, self.min_weight, out=distance)  # np.clip's, without its overhead
        return np.minimum(distance, 1.0, out=distance)

    def solve(self, q: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """Joint velocities in [rad/s], shape (n,), realising ``twist`` (6,) at ``q`` (n,)."""
        jac = self.kinematics.ee_jacobian(q)  # (6, n)
        weighted = jac * self.weights(q)  # J W, (6, n)
        lhs = weighted @ jac.T + self.damping_sq * self._eye6  # (6, 6)
        return weighted.T @ np.linalg.solve(lhs, twist)

    def ee_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.kinematics.ee_pose(q)
