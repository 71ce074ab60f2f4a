"""Pick and place (thesis §4.1.1): grasp a bottle standing on a marked X and stand it on another
marked spot, in 90 s.

Layout (world frame, table top z = 0, robot base at the origin facing +x), in [m]:

* a black X marks the start at (0.42, -0.15); the bottle (a cylinder 5 cm across and 12 cm tall,
  0.15 kg) stands on it, moved by up to ±1.5 cm in x and y and turned by up to ±0.5 rad at reset;
* a green ring marks the goal at (0.42, 0.15).

Subtasks: ``grasp`` (both finger pads on the bottle), ``lift`` (grasped with its bottom at least 3 cm
above the table) and ``place`` (standing upright within 3 cm of the goal centre, resting on the table
and released). ``place`` is success. Subtasks latch until the next reset. Involuntary resets:
``object_fell`` (the bottle's centre below ``FELL_OFF_Z``) and ``collision_table`` (a robot geom other
than the finger pads touching the table). A bottle knocked over on the table is not a reset: the
participant may stand it up again or reset.

The module also holds :func:`pick_and_place_plan`, the expert motion the other pick-and-place tasks
(practice blocks, barrier, shelf) reuse.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from server.sim.builders import (
    add_cross,
    add_free_cylinder,
    add_marker,
    add_visual,
    ee_yaw,
    fingers_touch,
    is_grasped,
    tilt_cos,
    top_down_rotation,
)
from server.sim.robots import RobotInfo
from server.sim.tasks._table_objects import TableObjectsTask
from server.sim.tasks.base import SceneHandles, TaskStatus, Waypoint, register_task

START_XY = (0.42, -0.15)  # [m] centre of the X
GOAL_XY = (0.42, 0.15)  # [m] centre of the goal ring
BOTTLE_RADIUS = 0.025  # [m]
BOTTLE_HALF_HEIGHT = 0.06  # [m]
GOAL_TOLERANCE = 0.03  # [m] bottle centre to goal centre, in the table plane
UPRIGHT_COS = float(np.cos(np.deg2rad(20.0)))  # the bottle axis may lean at most 20 deg
LIFT_HEIGHT = 0.03  # [m] bottle bottom above the table that counts as lifted
XY_JITTER = 0.015  # [m]
YAW_JITTER = 0.5  # [rad]

# Expert geometry, in [m].
_GRASP_BELOW_TOP = 0.04  # tool centre this far below the bottle's top: pads cover its upper third
_HOVER_ABOVE_TOP = 0.06  # approach and retreat height above the bottle's top
_CARRY_CLEARANCE = 0.05  # bottle bottom above the table while carried


@register_task
class PickPlace(TableObjectsTask):
    """Move a bottle from a marked X to another marked spot on the table."""

    name = "pick_place"
    description = "Grasp the bottle on the black X and stand it on the green spot."
    default_robot = "panda"
    time_limit_s = 90.0
    subtask_names: ClassVar[tuple[str, ...]] = ("grasp", "lift", "place")
    object_names: ClassVar[tuple[str, ...]] = ("bottle",)

    def build(self, spec: mujoco.MjSpec, robot: RobotInfo) -> None:
        add_cross(
            spec, "start_x", center=START_XY, half_length=0.04, rgba=(0.08, 0.08, 0.09, 1.0), line_width=0.01
        )
        add_marker(
            spec,
            "goal_spot",
            pos=(GOAL_XY[0], GOAL_XY[1], 0.001),
            half_size=(BOTTLE_RADIUS + GOAL_TOLERANCE, 0.0008, 0),
            rgba=(0.3, 0.72, 0.42, 1.0),
            geom_type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        )
        add_marker(
            spec,
            "goal_spot_inner",
            pos=(GOAL_XY[0], GOAL_XY[1], 0.0012),
            half_size=(BOTTLE_RADIUS + 0.004, 0.0009, 0),
            rgba=(0.92, 0.95, 0.9, 1.0),
            geom_type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        )
        bottle = add_free_cylinder(
            spec,
            "bottle",
            pos=(START_XY[0], START_XY[1], BOTTLE_HALF_HEIGHT),
            radius=BOTTLE_RADIUS,
            half_height=BOTTLE_HALF_HEIGHT,
            rgba=(0.22, 0.55, 0.78, 1.0),
            mass=0.15,
        )
        # A paler label band on the lower half, clear of where the fingers close.
        add_visual(
            bottle,
            "bottle_label",
            geom_type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=(BOTTLE_RADIUS + 0.0008, 0.018, 0),
            rgba=(0.95, 0.93, 0.85, 1.0),
            pos=(0, 0, -0.03),
        )

    def bind(self, handles: SceneHandles) -> None:
        super().bind(handles)
        [self._bottle_id], [self._bottle_geoms] = self._object_ids, self._object_geoms

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        start = [("bottle", START_XY, BOTTLE_HALF_HEIGHT)]
        self.place_objects(data, rng, start, xy_jitter=XY_JITTER, yaw_jitter=YAW_JITTER)

    def placed(self, data: mujoco.MjData) -> bool:
        """The bottle stands upright on the goal spot, resting on the table, out of the gripper."""
        x, y, z = data.xpos[self._bottle_id]
        on_goal = np.hypot(x - GOAL_XY[0], y - GOAL_XY[1]) <= GOAL_TOLERANCE
        resting = abs(z - BOTTLE_HALF_HEIGHT) < 0.01
        upright = tilt_cos(data, self._bottle_id) >= UPRIGHT_COS
        return bool(on_goal and resting and upright and not fingers_touch(self.h, self._bottle_geoms))

    def evaluate(self, data: mujoco.MjData) -> TaskStatus:
        grasped = is_grasped(self.h, self._bottle_geoms)
        bottom = data.xpos[self._bottle_id][2] - BOTTLE_HALF_HEIGHT
        success = self.placed(data)
        goal_distance = float(np.hypot(*(data.xpos[self._bottle_id][:2] - np.asarray(GOAL_XY))))
        return self.latched_status(
            {"grasp": grasped, "lift": grasped and bottom >= LIFT_HEIGHT, "place": success},
            success=success,
            involuntary_reset=self.table_rules(),
            metrics={"goal_distance_m": goal_distance},
        )

    def expert_plan(self, data: mujoco.MjData, rng: np.random.Generator) -> list[Waypoint]:
        """Top-down grasp of the bottle's upper part, lift, carry, stand it on the goal, release.

        ``rng`` adds up to ±3 mm to the release point, so demonstrations are not all identical.
        """
        x, y, _ = data.xpos[self._bottle_id]
        top = 2 * BOTTLE_HALF_HEIGHT
        grasp_z = top - _GRASP_BELOW_TOP
        gx, gy = np.asarray(GOAL_XY) + rng.uniform(-0.003, 0.003, size=2)
        return pick_and_place_plan(
            pick=(x, y, grasp_z),
            place=(gx, gy, grasp_z + 0.003),  # set down a touch high; it settles the last few mm
            rotation=top_down_rotation(ee_yaw(self.h)),  # a cylinder needs no particular yaw
            carry_z=grasp_z + _CARRY_CLEARANCE,
            hover_z=top + _HOVER_ABOVE_TOP,
        )


def pick_and_place_plan(
    *,
    pick: tuple[float, float, float],
    place: tuple[float, float, float],
    rotation: np.ndarray,
    carry_z: float,
    hover_z: float,
    place_rotation: np.ndarray | None = None,
    retreat_z: float | None = None,
    release_gripper: float = 0.0,
) -> list[Waypoint]:
    """The expert's pick-and-place motion as end-effector waypoints.

    Hover above ``pick`` at ``hover_z`` with the gripper open, descend to ``pick``, close, rise to
    ``carry_z``, carry to above ``place`` at ``carry_z``, descend, open to ``release_gripper`` and
    rise to ``retreat_z`` (default ``hover_z``).

    Args:
        pick: Tool centre point at the grasp, in [m] (world frame).
        place: Tool centre point at the release, in [m].
        rotation: Tool orientation (3, 3) for the grasp and the carry.
        carry_z: Height of the tool centre point while carrying, in [m].
        hover_z: Height of the approach above ``pick``, in [m].
        place_rotation: Tool orientation at the release; defaults to ``rotation``.
        retreat_z: Height of the final retreat above ``place``, in [m].
        release_gripper: Gripper command at release (0 fully open; more keeps the fingers nearer).
    """
    px, py, pz = pick
    gx, gy, gz = place
    place_rotation = rotation if place_rotation is None else place_rotation
    retreat_z = hover_z if retreat_z is None else retreat_z
    return [
        Waypoint(np.array([px, py, hover_z]), rotation, gripper=0.0, max_speed=0.35),
        Waypoint(np.array([px, py, pz]), rotation, gripper=0.0, tolerance_m=0.005, max_speed=0.15),
        Waypoint(np.array([px, py, pz]), rotation, gripper=1.0, hold_s=0.5, tolerance_m=0.006),
        Waypoint(np.array([px, py, carry_z]), rotation, gripper=1.0, max_speed=0.15),
        Waypoint(np.array([gx, gy, carry_z]), place_rotation, gripper=1.0, tolerance_m=0.008, max_speed=0.2),
        Waypoint(np.array([gx, gy, gz]), place_rotation, gripper=1.0, tolerance_m=0.005, max_speed=0.08),
        Waypoint(
            np.array([gx, gy, gz]), place_rotation, gripper=release_gripper, hold_s=0.5, tolerance_m=0.008
        ),
        Waypoint(np.array([gx, gy, retreat_z]), place_rotation, gripper=release_gripper, max_speed=0.2),
    ]
