"""Build a compiled task scene (floor, table, robot, task objects) and the helpers tasks share.

``Scene(task, robot)`` is the one factory: it never touches global state, so every session and every
test builds its own.
"""

from __future__ import annotations

import mujoco
import numpy as np

from server.sim.kinematics import new_spec
from server.sim.robots import RobotInfo, get_robot
from server.sim.robots.menagerie import use_menagerie_visuals
from server.sim.builders import add_fixture_box
from server.sim.robots.base import WORLD_CONAFFINITY, WORLD_CONTYPE
from server.sim.tasks import get_task
from server.sim.tasks.base import (
    FLOOR_Z,
    TABLE_THICKNESS,
    TABLE_X,
    TABLE_Y,
    SceneHandles,
    Task,
)


class Scene:
    """A compiled MuJoCo scene for one task on one robot.

    Args:
        task: Registered task name.
        robot: Registered robot name; defaults to the task's ``default_robot``.
    """

    def __init__(self, task: str, robot: str | None = None) -> None:
        task_cls = get_task(task)
        self.task: Task = task_cls()
        self.robot_name = robot or task_cls.default_robot
        definition = get_robot(self.robot_name)  # unknown robot -> UnknownNameError

        spec = new_spec()
        spec.modelname = f"{task}_{self.robot_name}"
        _add_room(spec)
        self.robot: RobotInfo = definition.attach(spec, spec.worldbody)
        # Menagerie meshes replace the primitives' looks when MENAGERIE_ROOT holds them (the
        # kinematics, masses and contacts stay those of the built-in model).
        use_menagerie_visuals(spec, self.robot)
        # The base stands on the table; their contact is not a collision.
        spec.add_exclude(bodyname1="world", bodyname2="robot_base")
        self.task.build(spec, self.robot)
        self.spec = spec
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)

        m = self.model
        arm_body_ids = frozenset(m.body(b).id for b in self.robot.arm_bodies)
        self.handles = SceneHandles(
            model=m,
            data=self.data,
            robot=self.robot,
            arm_qpos_adr=np.array([m.joint(j).qposadr[0] for j in self.robot.joint_names]),
            arm_dof_adr=np.array([m.joint(j).dofadr[0] for j in self.robot.joint_names]),
            ee_site_id=m.site(self.robot.ee_site).id,
            arm_body_ids=arm_body_ids,
            finger_geom_ids=frozenset(m.geom(g).id for g in self.robot.finger_geoms),
        )
        self.arm_actuator_ids = np.array([m.actuator(a).id for a in self.robot.arm_actuators])
        self.gripper_actuator_id = m.actuator(self.robot.gripper_actuator).id
        self.object_body_ids = np.array([m.body(b).id for b in self.task.object_names], dtype=int)
        self.task.bind(self.handles)

    @property
    def task_name(self) -> str:
        return self.task.name

    def reset(self, seed: int) -> None:
        """Put the robot at home with the gripper open and let the task place its objects."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self.handles.arm_qpos_adr] = self.robot.q_home
        d.ctrl[self.arm_actuator_ids] = self.robot.q_home
        d.ctrl[self.gripper_actuator_id] = self.robot.gripper_open_ctrl
        for name in ("finger_left_joint", "finger_right_joint"):
            d.qpos[m.joint(name).qposadr[0]] = self.robot.gripper_open_ctrl
        self.task.reset(d, np.random.default_rng(seed))
        mujoco.mj_forward(m, d)

    def arm_q(self) -> np.ndarray:
        """Current arm joint positions in [rad], shape (n,)."""
        return self.data.qpos[self.handles.arm_qpos_adr].copy()

    def ee_position(self) -> np.ndarray:
        return self.data.site_xpos[self.handles.ee_site_id].copy()


def _add_room(spec: mujoco.MjSpec) -> None:
    """Floor, table, lights and a default camera; the table top is z = 0."""
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.global_.offwidth = 640
    world = spec.worldbody
    world.add_light(pos=[0.3, -0.6, 1.8], dir=[-0.1, 0.3, -1], diffuse=[0.7, 0.7, 0.7])
    floor = world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=[0, 0, FLOOR_Z],
        size=[3, 3, 0.1],
        rgba=[0.82, 0.82, 0.8, 1],
    )
    floor.contype, floor.conaffinity = WORLD_CONTYPE, WORLD_CONAFFINITY
    cx, cy = (TABLE_X[0] + TABLE_X[1]) / 2, (TABLE_Y[0] + TABLE_Y[1]) / 2
    add_fixture_box(
        spec,
        "table",
        pos=(cx, cy, -TABLE_THICKNESS / 2),
        half_size=((TABLE_X[1] - TABLE_X[0]) / 2, (TABLE_Y[1] - TABLE_Y[0]) / 2, TABLE_THICKNESS / 2),
        rgba=(0.76, 0.64, 0.5, 1),
    )
    world.add_camera(name="overview", pos=[1.9, -1.2, 1.1], xyaxes=[0.53, 0.85, 0, -0.3, 0.19, 0.93])
