"""What every robot provides, and the shared builder for serial arms made of primitives.

A robot is registered by name in :data:`ROBOTS` as a :class:`RobotDefinition`. It attaches itself to a
parent body of an ``mujoco.MjSpec`` and returns a :class:`RobotInfo` describing its joints, limits,
actuators and end-effector site. Names inside the model are fixed (``joint1`` .. ``jointN``,
``ee_site``, ``gripper``) so tasks and maps never need a per-robot table.

Collision groups: arm geoms use ``contype=2, conaffinity=1`` and world/object geoms use
``contype=1, conaffinity=3``, so the arm collides with the table, obstacles and objects but never with
itself (the primitive links overlap near joints, and self-collision is not what the studies measure).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from server.kernel.registry import Registry

# Collision bit masks, see the module docstring.
ARM_CONTYPE, ARM_CONAFFINITY = 2, 1
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3

EE_SITE = "ee_site"
GRIPPER_ACTUATOR = "gripper"
GRIPPER_TENDON = "gripper_split"


@dataclass(frozen=True)
class RobotInfo:
    """Static description of an attached robot.

    Attributes:
        name: Registered robot name.
        joint_names: Arm joint names in kinematic order, shape (n,).
        q_home: Home configuration in [rad], shape (n,).
        q_lower: Lower joint position limits in [rad], shape (n,).
        q_upper: Upper joint position limits in [rad], shape (n,).
        velocity_limit: Joint speed limits in [rad/s], shape (n,).
        ee_site: Name of the end-effector (tool centre point) site.
        arm_actuators: Position actuators of the arm joints, same order as ``joint_names``.
        gripper_actuator: Position actuator of the gripper; its control is in [m] of finger travel.
        gripper_open_ctrl: Actuator control for a fully open gripper.
        gripper_closed_ctrl: Actuator control for a fully closed gripper.
        finger_geoms: Names of the finger pad geoms (for grasp detection).
        arm_bodies: Names of every body of the robot (for collision detection).
    """

    name: str
    joint_names: tuple[str, ...]
    q_home: np.ndarray
    q_lower: np.ndarray
    q_upper: np.ndarray
    velocity_limit: np.ndarray
    ee_site: str = EE_SITE
    arm_actuators: tuple[str, ...] = ()
    gripper_actuator: str = GRIPPER_ACTUATOR
    gripper_open_ctrl: float = 0.04
    gripper_closed_ctrl: float = 0.0
    finger_geoms: tuple[str, ...] = ()
    arm_bodies: tuple[str, ...] = field(default_factory=tuple)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def gripper_ctrl(self, command: float) -> float:
        """Actuator control for a gripper command in [0, 1] (0 open, 1 closed)."""
        return self.gripper_open_ctrl + command * (self.gripper_closed_ctrl - self.gripper_open_ctrl)


class RobotDefinition(abc.ABC):
    """A robot that can attach itself to a scene.

    Lifecycle: ``attach`` is called once per scene build, on the body that carries the robot base
    (usually mounted on the table). It must add bodies, joints (with ``range`` limits), position
    actuators named after the joints, a ``gripper`` actuator and an ``ee_site`` site, and return the
    :class:`RobotInfo`. It must not compile the spec.
    """

    name: str = ""
    #: Approximate reach from the base, in [m]; tasks keep their objects inside it.
    reach_m: float = 0.8

    @abc.abstractmethod
    def attach(self, spec: mujoco.MjSpec, parent: mujoco.MjsBody) -> RobotInfo: ...


ROBOTS: Registry[RobotDefinition] = Registry("robot")


def register_robot(cls: type[RobotDefinition]) -> type[RobotDefinition]:
    """Class decorator: instantiate and register a robot under ``cls.name``."""
    ROBOTS.add(cls.name, cls())
    return cls


def get_robot(name: str) -> RobotDefinition:
    return ROBOTS.get(name)


def robot_names() -> list[str]:
    return ROBOTS.names()


# --------------------------------------------------------------------------------------------------
# Shared builder for serial arms.


@dataclass(frozen=True)
class JointFrame:
    """Pose of a joint's body in its parent's frame; the joint rotates about the body's z axis.

    Attributes:
        pos: Body origin in the parent frame in [m], shape (3,).
        quat: Body orientation in the parent frame (w, x, y, z), shape (4,).
    """

    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]


def modified_dh_frame(a: float, d: float, alpha: float) -> JointFrame:
    """Frame of one joint from Craig's (modified) DH parameters.

    ``T = Rx(alpha) Tx(a) Rz(theta) Tz(d)``; the x terms commute and so do the z terms, so the body
    sits at ``a x + Rx(alpha) (0, 0, d)`` with orientation ``Rx(alpha)`` and the joint turns about z.
    """
    pos = (a, -np.sin(alpha) * d, np.cos(alpha) * d)
    quat = (np.cos(alpha / 2), np.sin(alpha / 2), 0.0, 0.0)
    return JointFrame(tuple(float(v) for v in pos), tuple(float(v) for v in quat))


def rpy_frame(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> JointFrame:
    """Frame of one joint from a URDF origin (xyz in [m], roll-pitch-yaw in [rad])."""
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.asarray(rpy, dtype=float), "XYZ")
    return JointFrame(tuple(float(v) for v in xyz), tuple(float(v) for v in quat))


#: Geom types of the arms' primitives.
CYLINDER, BOX, CAPSULE = mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE


def arm_geom(body: mujoco.MjsBody, **kwargs) -> mujoco.MjsGeom:
    """Add a visual+collision primitive to an arm body with the arm's collision masks."""
    geom = body.add_geom(**kwargs)
    geom.contype = ARM_CONTYPE
    geom.conaffinity = ARM_CONAFFINITY
    return geom


def gripper_arm_info(
    name: str,
    joints: list[str],
    actuators: list[str],
    bodies: list[str],
    pads: list[str],
    fingers: list[str],
    *,
    q_home: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    velocity_limit: np.ndarray,
) -> RobotInfo:
    """The :class:`RobotInfo` of an arm built as the built-in ones are: a ``robot_base`` body, the
    joints, actuators and bodies of :func:`add_serial_chain`, a ``hand`` body and the pads and fingers
    of :func:`add_parallel_gripper` (open at 0.04 m of travel, closed at 0). Limits in [rad], [rad/s]."""
    return RobotInfo(
        name=name,
        joint_names=tuple(joints),
        q_home=q_home.copy(),
        q_lower=q_lower.copy(),
        q_upper=q_upper.copy(),
        velocity_limit=velocity_limit.copy(),
        arm_actuators=tuple(actuators),
        gripper_open_ctrl=0.04,
        gripper_closed_ctrl=0.0,
        finger_geoms=tuple(pads),
        arm_bodies=("robot_base", *bodies, "hand", *fingers),
    )


class GripperArm(RobotDefinition):
    """A built-in arm: a ``robot_base`` body, a serial chain of primitives, a ``hand`` and a parallel
    gripper, put together in that order by :meth:`attach`.

    A subclass sets the joint limits and the chain's look as class attributes, the finger geometry in
    ``gripper`` (the keyword arguments of :func:`add_parallel_gripper`), and builds its own base and hand.
    """

    q_home: np.ndarray  # [rad], shape (n,)
    q_lower: np.ndarray  # [rad], shape (n,)
    q_upper: np.ndarray  # [rad], shape (n,)
    velocity_limit: np.ndarray  # [rad/s], shape (n,)
    link_radii: list[float]  # [m], one a link
    kp: list[float]  # position-servo stiffness, one a joint
    link_rgba: tuple[float, ...] = (0.92, 0.92, 0.94, 1.0)
    joint_rgba: tuple[float, ...] = (0.25, 0.27, 0.3, 1.0)
    gripper: dict[str, Any]  # the keyword arguments of add_parallel_gripper after the hand

    @abc.abstractmethod
    def frames(self) -> list[JointFrame]:
        """Each joint's frame in its parent link, base first."""

    @abc.abstractmethod
    def add_base(self, base: mujoco.MjsBody) -> None:
        """The geoms of the ``robot_base`` body, from the table up to joint 1."""

    @abc.abstractmethod
    def add_hand(self, last: mujoco.MjsBody) -> mujoco.MjsBody:
        """The ``hand`` body on the last link (and anything between them); returns the hand."""

    def attach(self, spec: mujoco.MjSpec, parent: mujoco.MjsBody) -> RobotInfo:
        base = parent.add_body(name="robot_base")
        self.add_base(base)
        last, joints, actuators, bodies = add_serial_chain(
            spec,
            base,
            self.frames(),
            q_lower=self.q_lower,
            q_upper=self.q_upper,
            link_radii=self.link_radii,
            kp=self.kp,
            link_rgba=self.link_rgba,
            joint_rgba=self.joint_rgba,
        )
        pads, fingers = add_parallel_gripper(spec, self.add_hand(last), **self.gripper)
        return gripper_arm_info(
            self.name, joints, actuators, bodies, pads, fingers, q_home=self.q_home, q_lower=self.q_lower,
            q_upper=self.q_upper, velocity_limit=self.velocity_limit,
        )


def add_link_capsule(
    body: mujoco.MjsBody, child_pos: np.ndarray, radius: float, rgba: tuple[float, ...]
) -> None:
    """A capsule from the body origin to the next joint origin (skipped when they coincide)."""
    child_pos = np.asarray(child_pos, dtype=float)
    if np.linalg.norm(child_pos) < 1e-6:
        return
    arm_geom(
        body,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=np.concatenate([np.zeros(3), child_pos]),
        size=[radius, 0, 0],
        rgba=rgba,
        density=600.0,
    )


def add_serial_chain(
    spec: mujoco.MjSpec,
    parent: mujoco.MjsBody,
    frames: list[JointFrame],
    *,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    link_radii: list[float],
    kp: list[float],
    link_rgba: tuple[float, ...] = (0.92, 0.92, 0.94, 1.0),
    joint_rgba: tuple[float, ...] = (0.25, 0.27, 0.3, 1.0),
    armature: float = 0.1,
    damping: float = 1.0,
) -> tuple[mujoco.MjsBody, list[str], list[str], list[str]]:
    """Build ``len(frames)`` revolute links, each with a position actuator of stiffness ``kp``.

    ``frames[0]`` places link 1 in ``parent``. Link i carries a capsule reaching link i+1's origin and
    a cylinder showing its joint axis. Arm bodies get gravity compensation, so the position servos
    track the integrated targets without a steady-state sag.

    Returns:
        The last link body, and the joint, actuator and body names in order.
    """
    n = len(frames)
    joints, actuators, bodies = [], [], []
    body = parent
    for i, frame in enumerate(frames):
        name = f"link{i + 1}"
        body = body.add_body(name=name, pos=frame.pos, quat=frame.quat, gravcomp=1.0)
        bodies.append(name)
        jname = f"joint{i + 1}"
        body.add_joint(
            name=jname,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[float(q_lower[i]), float(q_upper[i])],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=armature,
            damping=damping,
        )
        joints.append(jname)
        radius = link_radii[i]
        arm_geom(
            body,
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[radius * 1.15, radius * 1.1, 0],
            rgba=joint_rgba,
            density=600.0,
        )
        if i + 1 < n:
            add_link_capsule(body, np.asarray(frames[i + 1].pos), radius, link_rgba)
        act = spec.add_actuator(
            name=jname,
            target=jname,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrlrange=[float(q_lower[i]), float(q_upper[i])],
            ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        )
        # Position servo, critically damped for a unit effective inertia.
        act.set_to_position(kp=kp[i], kv=2.0 * np.sqrt(kp[i]))
        actuators.append(jname)
    return body, joints, actuators, bodies


def add_parallel_gripper(
    spec: mujoco.MjSpec,
    hand: mujoco.MjsBody,
    *,
    finger_travel: float,
    finger_offset: float,
    finger_length: float,
    finger_width: float,
    tcp_offset: float,
    rgba: tuple[float, ...] = (0.3, 0.3, 0.32, 1.0),
    pad_rgba: tuple[float, ...] = (0.1, 0.1, 0.1, 1.0),
) -> tuple[list[str], list[str]]:
    """Two fingers sliding along the hand's y axis, kept symmetric, driven by ``gripper``.

    The hand's z axis points out of the palm. Each finger travels ``finger_travel`` [m] from closed
    to open; ``finger_offset`` is the palm-to-finger-base distance along z. The ``ee_site`` is at
    ``tcp_offset`` along z, between the finger pads.

    Returns:
        The finger pad geom names and the finger body names.
    """
    pads, bodies = [], []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        bname = f"finger_{side}"
        finger = hand.add_body(name=bname, pos=[0, 0, finger_offset], gravcomp=1.0)
        bodies.append(bname)
        finger.add_joint(
            name=f"finger_{side}_joint",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[0, sign, 0],
            range=[0.0, finger_travel],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=0.01,
            damping=2.0,
        )
        pad_name = f"finger_{side}_pad"
        pad = arm_geom(
            finger,
            name=pad_name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, sign * (0.006), finger_length / 2],
            size=[finger_width / 2, 0.006, finger_length / 2],
            rgba=pad_rgba,
            density=800.0,
        )
        # High friction with torsional/rolling terms so a pinched object does not spin out.
        pad.friction = [1.5, 0.02, 0.001]
        pad.condim = 4
        pad.solref = [0.01, 1]
        pad.solimp = [0.95, 0.99, 0.001, 0.5, 2]
        pads.append(pad_name)
    # The actuator pulls a tendon that averages both finger joints, so each finger gets half of the
    # grip force and the equality only has to keep them symmetric. Driving one finger and leaving the
    # other to a soft equality lets a pinched object push the pair sideways (about 6 mm off centre).
    coupling = spec.add_equality(
        type=mujoco.mjtEq.mjEQ_JOINT, name1="finger_left_joint", name2="finger_right_joint"
    )
    coupling.data[0:5] = [0.0, 1.0, 0.0, 0.0, 0.0]  # right = 0 + 1 * left
    coupling.solref = [0.005, 1.0]
    coupling.solimp = [0.95, 0.99, 0.001, 0.5, 2]
    split = spec.add_tendon(name=GRIPPER_TENDON)
    split.wrap_joint("finger_left_joint", 0.5)
    split.wrap_joint("finger_right_joint", 0.5)
    act = spec.add_actuator(
        name=GRIPPER_ACTUATOR,
        target=GRIPPER_TENDON,
        trntype=mujoco.mjtTrn.mjTRN_TENDON,
        ctrlrange=[0.0, finger_travel],
        ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        forcerange=[-100.0, 100.0],
        forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
    )
    # Tendon length is the mean finger travel [m]; 2000 N/m on it is 1000 N/m on each finger.
    act.set_to_position(kp=2000.0, kv=40.0)
    hand.add_site(name=EE_SITE, pos=[0, 0, tcp_offset], size=[0.008, 0, 0], rgba=[1, 0.3, 0.1, 0.6])
    return pads, bodies
