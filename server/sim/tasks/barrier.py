"""Barrier pick and place (thesis §4.2, Fig. 4.10a): move a cube onto a raised platform without
touching the barrier that stands between them.

Layout (world frame, table top z = 0, robot base at the origin facing +x), in [m]:

* the cube (4 cm) starts on a marked square at (0.42, -0.18), moved by up to ±1.5 cm in x and y and
  turned by up to ±0.3 rad at reset;
* the barrier is a wall in the plane y = 0: x ∈ [0.24, 0.60], 2 cm thick, 12 cm tall;
* the platform is a block 14 × 14 cm and 5 cm tall centred at (0.42, 0.18).

Subtasks (latched until the next reset): ``grasp`` (both pads on the cube), ``over_barrier`` (held
and carried past the barrier's plane), ``place`` (resting on the platform top, released). ``place``
is success. Involuntary resets: ``collision_barrier`` when any part of the robot or the cube touches
the barrier, ``object_fell`` and ``collision_table`` as in every table task.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from server.sim.builders import add_fixture_box, add_outline, fingers_touch, geoms_of_bodies, is_grasped, touching
from server.sim.robots import RobotInfo
from server.sim.tasks._table_objects import TableObjectsTask, add_block
from server.sim.tasks.base import SceneHandles, TaskStatus, Waypoint, register_task
from server.sim.tasks.pick_place import pick_and_place_plan

CUBE_HALF = 0.02  # [m]
START_XY = (0.42, -0.18)  # [m]
BARRIER_X = (0.24, 0.60)  # [m] extent of the wall along x
BARRIER_HALF_THICKNESS = 0.01  # [m]; the wall is centred on y = 0
BARRIER_HEIGHT = 0.12  # [m]
PLATFORM_CENTER = (0.42, 0.18)  # [m]
PLATFORM_HALF = 0.07  # [m] half side of the square platform
PLATFORM_HEIGHT = 0.05  # [m]
XY_JITTER = 0.015  # [m]
YAW_JITTER = 0.3  # [rad]

_HOVER_Z = 0.10  # [m] tool centre above the cube before the grasp
_CARRY_Z = 0.21  # [m] tool centre while carrying: the cube's bottom clears the wall by 7 cm


@register_task
class Barrier(TableObjectsTask):
    """Carry a cube over a barrier onto a raised platform without touching the barrier."""

    name = "barrier"
    description = "Put the cube on the platform without touching the barrier."
    default_robot = "gen3_lite"
    time_limit_s = 240.0
    subtask_names: ClassVar[tuple[str, ...]] = ("grasp", "over_barrier", "place")
    object_names: ClassVar[tuple[str, ...]] = ("cube",)

    def build(self, spec: mujoco.MjSpec, robot: RobotInfo) -> None:
        add_outline(
            spec, "cube_start", center=START_XY, half_extent=(0.035, 0.035), rgba=(0.18, 0.2, 0.24, 1.0)
        )
        add_fixture_box(
            spec,
            "barrier",
            pos=((BARRIER_X[0] + BARRIER_X[1]) / 2, 0.0, BARRIER_HEIGHT / 2),
            half_size=((BARRIER_X[1] - BARRIER_X[0]) / 2, BARRIER_HALF_THICKNESS, BARRIER_HEIGHT / 2),
            rgba=(0.86, 0.33, 0.27, 1.0),
        )
        add_fixture_box(
            spec,
            "platform",
            pos=(PLATFORM_CENTER[0], PLATFORM_CENTER[1], PLATFORM_HEIGHT / 2),
            half_size=(PLATFORM_HALF, PLATFORM_HALF, PLATFORM_HEIGHT / 2),
            rgba=(0.35, 0.62, 0.48, 1.0),
        )
        add_block(spec, "cube", center=(START_XY[0], START_XY[1], CUBE_HALF), half=CUBE_HALF, rgba=(0.98, 0.78, 0.25, 1.0))

    def bind(self, handles: SceneHandles) -> None:
        super().bind(handles)
        [self._cube_id], [self._cube_geoms] = self._object_ids, self._object_geoms
        self._barrier_geoms = frozenset({handles.model.geom("barrier").id})
        self._robot_geoms = geoms_of_bodies(handles.model, handles.arm_body_ids)

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        self.place_objects(data, rng, [("cube", START_XY, CUBE_HALF)], xy_jitter=XY_JITTER, yaw_jitter=YAW_JITTER)

    def on_platform(self, data: mujoco.MjData) -> bool:
        """The cube rests on the platform top (centre over it, one half-side above it), released."""
        x, y, z = data.xpos[self._cube_id]
        over = abs(x - PLATFORM_CENTER[0]) <= PLATFORM_HALF and abs(y - PLATFORM_CENTER[1]) <= PLATFORM_HALF
        resting = abs(z - (PLATFORM_HEIGHT + CUBE_HALF)) < 0.01
        return bool(over and resting and not fingers_touch(self.h, self._cube_geoms))

    def involuntary_reset(self, data: mujoco.MjData) -> str | None:
        """``collision_barrier`` when the robot or the cube touches the barrier, else the table rules."""
        if touching(data, self._robot_geoms | self._cube_geoms, self._barrier_geoms):
            return "collision_barrier"
        return self.table_rules()

    def evaluate(self, data: mujoco.MjData) -> TaskStatus:
        grasped = is_grasped(self.h, self._cube_geoms)
        past = data.xpos[self._cube_id][1] > BARRIER_HALF_THICKNESS + CUBE_HALF
        success = self.on_platform(data)
        return self.latched_status(
            {"grasp": grasped, "over_barrier": grasped and past, "place": success},
            success=success,
            involuntary_reset=self.involuntary_reset(data),
        )

    def expert_plan(self, data: mujoco.MjData, rng: np.random.Generator) -> list[Waypoint]:
        """Top-down grasp aligned with the cube's faces, rise well above the wall, carry across,
        set the cube on the platform. ``rng`` moves the drop spot by up to ±1 cm."""
        (x, y, _), rotation = self.top_down_grasp(data, self._cube_id)
        gx, gy = np.asarray(PLATFORM_CENTER) + rng.uniform(-0.01, 0.01, size=2)
        return pick_and_place_plan(
            pick=(x, y, CUBE_HALF),
            place=(gx, gy, PLATFORM_HEIGHT + CUBE_HALF + 0.004),
            rotation=rotation,
            carry_z=_CARRY_Z,
            hover_z=_HOVER_Z,
            retreat_z=_CARRY_Z,
        )
