"""Arm-only kinematics for a registered robot: end-effector pose and Jacobian at a given q.

Action maps and the scripted expert use this instead of the live scene, so a map never reads or
perturbs the simulation it drives. The robot base sits at the world origin with identity orientation,
exactly as it does in every task scene, so world-frame twists mean the same in both.
"""

from __future__ import annotations

from functools import lru_cache

import mujoco
import numpy as np

from server.sim.robots import RobotInfo, get_robot


def new_spec() -> mujoco.MjSpec:
    """An empty spec with the project's compiler and solver settings (angles in radians)."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.noslip_iterations = 2
    return spec


class RobotKinematics:
    """Forward kinematics and the end-effector Jacobian of one robot.

    Args:
        robot: Registered robot name.
    """

    def __init__(self, robot: str) -> None:
        spec = new_spec()
        self.info: RobotInfo = get_robot(robot).attach(spec, spec.worldbody)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.n = self.info.n_joints
        self._qadr = np.array([self.model.joint(j).qposadr[0] for j in self.info.joint_names])
        self._dadr = np.array([self.model.joint(j).dofadr[0] for j in self.info.joint_names])
        self._site = self.model.site(self.info.ee_site).id
        self._jacp = np.zeros((3, self.model.nv))
        self._jacr = np.zeros((3, self.model.nv))

    @property
    def name(self) -> str:
        return self.info.name

    def _set(self, q: np.ndarray) -> None:
        self.data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def ee_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position in [m], shape (3,), and rotation matrix, shape (3, 3), at ``q``."""
        self._set(q)
        return self.data.site_xpos[self._site].copy(), self.data.site_xmat[self._site].reshape(3, 3).copy()

    def ee_jacobian(self, q: np.ndarray) -> np.ndarray:
        """World-frame end-effector Jacobian at ``q``, shape (6, n): rows are (v, omega)."""
        self._set(q)
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self._site)
        return np.vstack([self._jacp[:, self._dadr], self._jacr[:, self._dadr]])


@lru_cache(maxsize=None)
def robot_info(robot: str) -> RobotInfo:
    """The static :class:`RobotInfo` of a registered robot (built once per process)."""
    return RobotKinematics(robot).info
