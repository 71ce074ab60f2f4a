"""Franka Emika Panda: 7 DOF arm plus a parallel gripper, from Franka's published kinematics.

Kinematics are Franka's modified (Craig) DH parameters; the flange is 0.107 m along joint 7's z axis,
the hand is turned -45 deg about it, and the tool centre point is 0.1034 m beyond the flange.
Visual geometry is stylised primitives (capsules and cylinders), so nothing is downloaded.
"""

from __future__ import annotations

import mujoco
import numpy as np

from server.sim.robots.base import (
    BOX,
    CAPSULE,
    CYLINDER,
    GripperArm,
    JointFrame,
    arm_geom,
    modified_dh_frame,
    register_robot,
)

# (a, d, alpha) per joint, Craig's convention, in [m] and [rad].
PANDA_DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
]
PANDA_FLANGE_D = 0.107
PANDA_WHITE = (0.92, 0.92, 0.94, 1.0)


@register_robot
class Panda(GripperArm):
    name = "panda"
    reach_m = 0.85
    q_lower = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    q_upper = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    velocity_limit = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
    # Gripper pointing down in front of the base: Franka's usual "ready" pose.
    q_home = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, np.pi / 4])
    link_radii = [0.06, 0.06, 0.06, 0.055, 0.055, 0.05, 0.045]
    kp = [6000.0] * 7
    gripper = dict(finger_travel=0.04, finger_offset=0.058, finger_length=0.05, finger_width=0.02, tcp_offset=0.1034)

    def frames(self) -> list[JointFrame]:
        return [modified_dh_frame(a, d, alpha) for a, d, alpha in PANDA_DH]

    def add_base(self, base: mujoco.MjsBody) -> None:
        arm_geom(base, type=CYLINDER, pos=[0, 0, 0.05], size=[0.09, 0.05, 0], rgba=PANDA_WHITE)
        # Link 1's frame sits 0.333 m up; show the column from the base to it.
        arm_geom(base, type=CAPSULE, fromto=[0, 0, 0.1, 0, 0, 0.28], size=[0.06, 0, 0], rgba=PANDA_WHITE)

    def add_hand(self, last: mujoco.MjsBody) -> mujoco.MjsBody:
        # Joint 7's link carries the flange; the hand is rotated -45 deg about z as on the real arm.
        arm_geom(last, type=CYLINDER, pos=[0, 0, PANDA_FLANGE_D / 2], size=[0.04, PANDA_FLANGE_D / 2, 0], rgba=PANDA_WHITE)
        quat = np.zeros(4)
        mujoco.mju_axisAngle2Quat(quat, np.array([0.0, 0.0, 1.0]), -np.pi / 4)
        hand = last.add_body(name="hand", pos=[0, 0, PANDA_FLANGE_D], quat=quat, gravcomp=1.0)
        arm_geom(hand, type=BOX, pos=[0, 0, 0.03], size=[0.03, 0.1, 0.03], rgba=PANDA_WHITE)
        return hand
