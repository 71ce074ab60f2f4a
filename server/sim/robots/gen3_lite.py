"""Kinova Gen3 Lite: 6 DOF arm plus a two-finger gripper, from Kinova's published kinematics.

The joint origins, axes and limits are those of Kinova's ROS 2 description,
``Kinovarobotics/ros2_kortex``, file ``kortex_description/arms/gen3_lite/6dof/urdf/gen3_lite_macro.xacro``
(joints ``joint_1`` .. ``joint_6``), and the tool frame is the ``tool_frame_joint`` origin of
``kortex_description/grippers/gen3_lite_2f/urdf/gen3_lite_2f_macro.xacro`` (0.130 m along the
end-effector link's z axis). Every joint of that description turns about its own +z axis, so each
URDF origin becomes a body frame directly.

The real gripper closes its fingers on revolute linkages; here two prismatic fingers slide along the
hand's y axis (where the real finger bases sit, y = +-0.0305 m), which keeps the pinch geometry and
the control (finger opening in [m]) the same as the Panda's. Visual geometry is stylised primitives
in Kinova's grey and black, so nothing is downloaded.
"""

from __future__ import annotations

import mujoco
import numpy as np

from server.sim.robots.base import (
    BOX,
    CYLINDER,
    GripperArm,
    JointFrame,
    arm_geom,
    register_robot,
    rpy_frame,
)

# Per joint: URDF origin xyz [m], origin rpy [rad], lower and upper position limits [rad] and velocity
# limit [rad/s], copied from Kinovarobotics/ros2_kortex,
# kortex_description/arms/gen3_lite/6dof/urdf/gen3_lite_macro.xacro. Every axis there is (0, 0, 1).
GEN3_LITE_JOINTS = [
    # xyz                      rpy                      lower   upper  velocity
    ((0.0, 0.0, 0.12825), (0.0, 0.0, 0.0), -2.69, 2.69, 1.6),
    ((0.0, -0.03, 0.115), (1.5708, 0.0, 0.0), -2.69, 2.69, 1.6),
    ((0.0, 0.28, 0.0), (-3.1416, 0.0, 0.0), -2.69, 2.69, 1.6),
    ((0.0, -0.14, 0.02), (1.5708, 0.0, 0.0), -2.59, 2.59, 1.6),
    ((0.0285, 0.0, 0.105), (0.0, 1.5708, 0.0), -2.57, 2.57, 1.6),
    ((-0.105, 0.0, 0.0285), (0.0, -1.5708, 0.0), -2.59, 2.59, 3.2),
]
# Tool centre point along the end-effector link's z axis [m] (gen3_lite_2f_macro.xacro, tool_frame_joint).
GEN3_LITE_TCP_D = 0.130

KINOVA_GREY = (0.80, 0.82, 0.82, 1.0)
KINOVA_BLACK = (0.12, 0.12, 0.13, 1.0)


@register_robot
class Gen3Lite(GripperArm):
    name = "gen3_lite"
    # Kinova's specification sheet gives a 760 mm reach.
    reach_m = 0.76
    q_lower, q_upper, velocity_limit = (np.array(column) for column in list(zip(*GEN3_LITE_JOINTS))[2:])
    # Gripper pointing straight down with its fingers closing along world y, tool centre point at
    # (0.35, 0, 0.25) m (in front of the base, above the table), elbow up; found by inverse kinematics.
    q_home = np.array([-0.1347, -0.375, 1.2726, 1.5708, 1.494, 1.4361])
    link_radii = [0.045, 0.042, 0.04, 0.035, 0.035, 0.035]
    kp = [5000.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0]
    link_rgba = KINOVA_GREY
    joint_rgba = KINOVA_BLACK
    gripper = dict(
        finger_travel=0.04,
        finger_offset=0.075,
        finger_length=0.06,
        finger_width=0.022,
        tcp_offset=GEN3_LITE_TCP_D,
        rgba=KINOVA_GREY,
        pad_rgba=KINOVA_BLACK,
    )

    def frames(self) -> list[JointFrame]:
        return [rpy_frame(xyz, rpy) for xyz, rpy, *_ in GEN3_LITE_JOINTS]

    def add_base(self, base: mujoco.MjsBody) -> None:
        # The base column, from the table up to joint 1.
        arm_geom(base, type=CYLINDER, pos=[0, 0, 0.055], size=[0.05, 0.055, 0], rgba=KINOVA_GREY)

    def add_hand(self, last: mujoco.MjsBody) -> mujoco.MjsBody:
        # The end-effector link is the gripper base: a black body from the wrist to the finger roots.
        hand = last.add_body(name="hand", gravcomp=1.0)
        arm_geom(hand, type=CYLINDER, pos=[0, 0, 0.03], size=[0.035, 0.03, 0], rgba=KINOVA_BLACK)
        arm_geom(hand, type=BOX, pos=[0, 0, 0.067], size=[0.02, 0.05, 0.008], rgba=KINOVA_GREY)
        return hand
