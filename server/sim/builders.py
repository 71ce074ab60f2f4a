"""Builders and contact queries that tasks share (no task imports here, to avoid cycles)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from server.sim.robots.base import WORLD_CONAFFINITY, WORLD_CONTYPE

if TYPE_CHECKING:  # the tasks package imports this module
    from server.sim.tasks.base import SceneHandles


def add_fixture_box(
    spec: mujoco.MjSpec,
    name: str,
    *,
    pos: Iterable[float],
    half_size: Iterable[float],
    rgba: Iterable[float],
    quat: Iterable[float] = (1, 0, 0, 0),
    parent: mujoco.MjsBody | None = None,
) -> mujoco.MjsGeom:
    """A static box geom (table, barrier, shelf board, bin wall) that collides with everything."""
    body = parent if parent is not None else spec.worldbody
    geom = body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=list(pos),
        quat=list(quat),
        size=list(half_size),
        rgba=list(rgba),
    )
    geom.contype, geom.conaffinity = WORLD_CONTYPE, WORLD_CONAFFINITY
    return geom


def add_marker(
    spec: mujoco.MjSpec,
    name: str,
    *,
    pos: Iterable[float],
    half_size: Iterable[float],
    rgba: Iterable[float],
    geom_type: mujoco.mjtGeom = mujoco.mjtGeom.mjGEOM_BOX,
) -> mujoco.MjsGeom:
    """A visual-only marker (target spot, boundary line) that nothing collides with."""
    return _visual_only(spec.worldbody, name=name, type=geom_type, pos=list(pos), size=list(half_size), rgba=list(rgba))


def _visual_only(body: mujoco.MjsBody, **geom) -> mujoco.MjsGeom:
    """A geom on ``body`` with the keyword arguments ``geom``, drawn in group 1 and colliding with nothing."""
    added = body.add_geom(**geom)
    added.contype = added.conaffinity = 0
    added.group = 1
    return added


def add_free_box(
    spec: mujoco.MjSpec,
    name: str,
    *,
    pos: Iterable[float],
    half_size: Iterable[float],
    rgba: Iterable[float],
    mass: float,
    friction: tuple[float, float, float] = (1.0, 0.01, 0.0005),
) -> mujoco.MjsBody:
    """A free-floating box object whose body is ``name`` and geom ``name + '_geom'``."""
    return _add_free_body(spec, name, pos, mujoco.mjtGeom.mjGEOM_BOX, list(half_size), rgba, mass, friction)


def _add_free_body(
    spec: mujoco.MjSpec,
    name: str,
    pos: Iterable[float],
    geom_type: mujoco.mjtGeom,
    size: list[float],
    rgba: Iterable[float],
    mass: float,
    friction: tuple[float, float, float],
) -> mujoco.MjsBody:
    """A free body ``name`` with one colliding geom ``name + '_geom'`` of ``geom_type`` and ``size``."""
    body = spec.worldbody.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}_free")
    geom = body.add_geom(
        name=f"{name}_geom", type=geom_type, size=size, rgba=list(rgba), mass=mass, friction=list(friction), condim=4
    )
    geom.contype, geom.conaffinity = WORLD_CONTYPE, WORLD_CONAFFINITY
    return body


def set_free_pose(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    body: str,
    pos: Iterable[float],
    quat: Iterable[float] = (1, 0, 0, 0),
) -> None:
    """Place a free body (its first joint must be the free joint) and zero its velocity."""
    joint_id = model.body(body).jntadr[0]
    qadr, dadr = model.jnt_qposadr[joint_id], model.jnt_dofadr[joint_id]
    data.qpos[qadr : qadr + 3] = list(pos)
    data.qpos[qadr + 3 : qadr + 7] = list(quat)
    data.qvel[dadr : dadr + 6] = 0.0


def geoms_of_bodies(model: mujoco.MjModel, body_ids: Iterable[int]) -> frozenset[int]:
    ids = set(body_ids)
    return frozenset(g for g in range(model.ngeom) if model.geom_bodyid[g] in ids)


def contact_pairs(data: mujoco.MjData) -> Iterable[tuple[int, int]]:
    """Geom id pairs of the active contacts."""
    geom = data.contact.geom
    return ((int(geom[i, 0]), int(geom[i, 1])) for i in range(data.ncon))


def touching(data: mujoco.MjData, geoms_a: frozenset[int], geoms_b: frozenset[int]) -> bool:
    """Whether any geom of ``geoms_a`` is in contact with any geom of ``geoms_b``."""
    for g1, g2 in contact_pairs(data):
        if (g1 in geoms_a and g2 in geoms_b) or (g2 in geoms_a and g1 in geoms_b):
            return True
    return False


def arm_touches(handles: SceneHandles, geoms: frozenset[int]) -> bool:
    """Whether any part of the robot touches one of ``geoms`` (a barrier, shelf or the table)."""
    m = handles.model
    arm = handles.arm_body_ids
    for g1, g2 in contact_pairs(handles.data):
        if (m.geom_bodyid[g1] in arm and g2 in geoms) or (m.geom_bodyid[g2] in arm and g1 in geoms):
            return True
    return False


def is_grasped(handles: SceneHandles, object_geoms: frozenset[int]) -> bool:
    """Both finger pads touch the object: it is held in the gripper."""
    touched = set()
    for g1, g2 in contact_pairs(handles.data):
        if g1 in handles.finger_geom_ids and g2 in object_geoms:
            touched.add(g1)
        elif g2 in handles.finger_geom_ids and g1 in object_geoms:
            touched.add(g2)
    return len(touched) >= 2


# --------------------------------------------------------------------------------------------------
# Helpers shared by the manipulation tasks (objects, placement, orientation, contact rules).


def add_free_cylinder(
    spec: mujoco.MjSpec,
    name: str,
    *,
    pos: Iterable[float],
    radius: float,
    half_height: float,
    rgba: Iterable[float],
    mass: float,
    friction: tuple[float, float, float] = (1.0, 0.01, 0.0005),
) -> mujoco.MjsBody:
    """A free-floating upright cylinder (bottle, puck) whose body is ``name``, geom ``name + '_geom'``.

    Args:
        radius: Cylinder radius in [m].
        half_height: Half of the cylinder's height in [m]; the body origin is its centre.
        mass: Mass in [kg].
    """
    return _add_free_body(spec, name, pos, mujoco.mjtGeom.mjGEOM_CYLINDER, [radius, half_height, 0], rgba, mass, friction)


def add_visual(
    body: mujoco.MjsBody,
    name: str,
    *,
    geom_type: mujoco.mjtGeom,
    size: Iterable[float],
    rgba: Iterable[float],
    pos: Iterable[float] = (0, 0, 0),
) -> mujoco.MjsGeom:
    """A massless, visual-only geom on ``body`` (a bottle cap, a label); nothing collides with it."""
    return _visual_only(body, name=name, type=geom_type, pos=list(pos), size=list(size), rgba=list(rgba), mass=0.0)


def add_outline(
    spec: mujoco.MjSpec,
    name: str,
    *,
    center: tuple[float, float],
    half_extent: tuple[float, float],
    rgba: Iterable[float],
    line_width: float = 0.008,
    z: float = 0.0,
) -> list[mujoco.MjsGeom]:
    """A rectangular outline of four visual-only strips lying just above height ``z``.

    The strips sit outside the rectangle ``center ± half_extent`` (in [m]), so the marked area is
    exactly the rectangle's interior. Returns the four marker geoms.
    """
    cx, cy = center
    hx, hy = half_extent
    w = line_width / 2
    thickness = 0.0008
    lift = z + thickness + 0.0002  # clear of the surface below, so the strips never flicker
    strips = [
        ("xp", (cx + hx + w, cy, lift), (w, hy + 2 * w, thickness)),
        ("xn", (cx - hx - w, cy, lift), (w, hy + 2 * w, thickness)),
        ("yp", (cx, cy + hy + w, lift), (hx, w, thickness)),
        ("yn", (cx, cy - hy - w, lift), (hx, w, thickness)),
    ]
    return [
        add_marker(spec, f"{name}_{tag}", pos=pos, half_size=size, rgba=rgba) for tag, pos, size in strips
    ]


def add_cross(
    spec: mujoco.MjSpec,
    name: str,
    *,
    center: tuple[float, float],
    half_length: float,
    rgba: Iterable[float],
    line_width: float = 0.008,
    z: float = 0.0,
) -> list[mujoco.MjsGeom]:
    """A visual-only "X" of two crossed strips centred at ``center`` (in [m]) on height ``z``."""
    geoms = []
    thickness = 0.0008
    for tag, angle in (("a", np.pi / 4), ("b", -np.pi / 4)):
        geom = add_marker(
            spec,
            f"{name}_{tag}",
            pos=(center[0], center[1], z + thickness + 0.0002),
            half_size=(half_length, line_width / 2, thickness),
            rgba=rgba,
        )
        geom.quat = list(yaw_quat(angle))
        geoms.append(geom)
    return geoms


def yaw_quat(yaw: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z), shape (4,), of a rotation by ``yaw`` [rad] about world z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def top_down_rotation(yaw: float) -> np.ndarray:
    """End-effector rotation, shape (3, 3), pointing the gripper straight down, turned by ``yaw``.

    The tool z axis points along world -z; ``yaw`` [rad] is the heading of the tool x axis, so the
    fingers close along ``(sin yaw, -cos yaw, 0)``.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ np.diag([1.0, -1.0, -1.0])


def ee_yaw(handles: SceneHandles) -> float:
    """Heading [rad] of the end-effector's x axis projected on the table plane."""
    rot = handles.data.site_xmat[handles.ee_site_id].reshape(3, 3)
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def body_yaw(data: mujoco.MjData, body_id: int) -> float:
    """Heading [rad] of a body's x axis projected on the table plane."""
    rot = data.xmat[body_id].reshape(3, 3)
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def grasp_yaw(object_yaw: float, reference_yaw: float, symmetry: float = np.pi / 2) -> float:
    """The yaw [rad] equivalent to ``object_yaw`` modulo ``symmetry`` that is closest to ``reference_yaw``.

    A cube can be grasped across either pair of faces (``symmetry`` = π/2); choosing the one nearest
    the gripper's current heading keeps the wrist from turning more than it must.
    """
    k = np.round((reference_yaw - object_yaw) / symmetry)
    return float(object_yaw + k * symmetry)


def jittered_pose(
    rng: np.random.Generator,
    xy: tuple[float, float],
    *,
    xy_jitter: float,
    yaw_jitter: float,
    base_yaw: float = 0.0,
) -> tuple[float, float, float]:
    """``(x, y, yaw)``: ``xy`` in [m] moved uniformly by up to ``xy_jitter`` [m] per axis, and
    ``base_yaw`` turned uniformly by up to ``yaw_jitter`` [rad]. Draws exactly three numbers."""
    dx, dy, dyaw = rng.uniform(-1.0, 1.0, size=3)
    return xy[0] + xy_jitter * dx, xy[1] + xy_jitter * dy, base_yaw + yaw_jitter * dyaw


def arm_touches_except_fingers(handles: SceneHandles, geoms: frozenset[int]) -> bool:
    """Whether any robot geom other than the finger pads touches one of ``geoms``.

    Finger pads brushing a support surface (the table, a shelf board) while they grasp a low object
    are part of normal manipulation; a link, the wrist or the hand touching it is a collision.
    """
    m = handles.model
    arm, fingers = handles.arm_body_ids, handles.finger_geom_ids
    for g1, g2 in contact_pairs(handles.data):
        for robot_geom, other in ((g1, g2), (g2, g1)):
            if other in geoms and m.geom_bodyid[robot_geom] in arm and robot_geom not in fingers:
                return True
    return False


def fingers_touch(handles: SceneHandles, object_geoms: frozenset[int]) -> bool:
    """Whether either finger pad touches the object (it is not yet released)."""
    return touching(handles.data, handles.finger_geom_ids, object_geoms)


def lowest_object_z(data: mujoco.MjData, body_ids: Iterable[int]) -> float:
    """The lowest centre height [m] among the given bodies (compare with ``FELL_OFF_Z``)."""
    return float(min(data.xpos[b][2] for b in body_ids))


def tilt_cos(data: mujoco.MjData, body_id: int) -> float:
    """Cosine of the angle between a body's z axis and world z (1 = upright, 0 = lying down)."""
    return float(data.xmat[body_id].reshape(3, 3)[2, 2])


def table_reset_reason(
    handles: SceneHandles,
    *,
    object_body_ids: Iterable[int],
    table_geoms: frozenset[int],
    fell_off_z: float,
) -> str | None:
    """The involuntary-reset reason every table task shares, or None.

    ``"object_fell"`` when an object's centre is below ``fell_off_z`` [m] (it left the table), and
    ``"collision_table"`` when a robot geom other than the finger pads touches the table.
    """
    ids = list(object_body_ids)
    if ids and lowest_object_z(handles.data, ids) < fell_off_z:
        return "object_fell"
    if arm_touches_except_fingers(handles, table_geoms):
        return "collision_table"
    return None


class SubtaskLatch:
    """Subtask flags that stay true from the moment they are reached until the next episode reset.

    A task calls :meth:`clear` in ``reset`` and :meth:`update` in ``evaluate``, so an outcome of
    "partial" reflects progress made earlier in the episode (a bottle grasped and then dropped) and
    not only the current state.

    Args:
        names: Subtask names, in the task's order.
    """

    def __init__(self, names: Iterable[str]) -> None:
        self.names = tuple(names)
        self.clear()

    def clear(self) -> None:
        self.flags = {name: False for name in self.names}

    def update(self, current: dict[str, bool]) -> dict[str, bool]:
        """Latch the flags that are true now; returns a copy of every latched flag."""
        for name, done in current.items():
            if done:
                self.flags[name] = True
        return dict(self.flags)

    def outcome(self, success: bool) -> str:
        """ "complete" on success, "partial" if any subtask was reached, else "failed"."""
        if success:
            return "complete"
        return "partial" if any(self.flags.values()) else "failed"
