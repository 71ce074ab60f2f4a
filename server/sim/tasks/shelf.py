"""Shelf pick and place (thesis §4.2, Fig. 4.10b): take a cube from a raised shelf and put it in an
open box on the table.

Layout (world frame, table top z = 0, robot base at the origin facing +x), in [m]:

* the shelf is a board 16 × 16 cm whose top is 0.20 above the table, centred at (0.40, 0.16), held
  by two posts under its far corners (x = 0.47, y = 0.09 and 0.23);
* the cube (4 cm) starts on the board at (0.39, 0.16), moved by up to ±1.5 cm in x and y and turned
  by up to ±0.3 rad at reset;
* the box is open at the top, 16 × 16 cm inside, with 6 cm walls, centred at (0.40, -0.17).

Subtasks (latched until the next reset): ``grasp`` (both pads on the cube), ``off_shelf`` (held and
not touching the board), ``place`` (inside the box, below the wall tops, released). ``place`` is success.
Involuntary resets: ``collision_shelf`` when any robot geom touches a post or a robot geom other than
the finger pads touches the board (pads may brush the board while grasping, as they may the table),
``object_fell`` and ``collision_table`` as in every table task.

The shelf is no farther out than 0.43 m: at shelf height the Gen3 Lite (760 mm reach) can point its
gripper straight down only within about 0.45 m of its base.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from server.sim.builders import (
    SubtaskLatch,
    add_fixture_box,
    add_free_box,
    arm_touches,
    arm_touches_except_fingers,
    body_yaw,
    ee_yaw,
    fingers_touch,
    geoms_of_bodies,
    grasp_yaw,
    is_grasped,
    jittered_pose,
    set_free_pose,
    table_reset_reason,
    top_down_rotation,
    touching,
    yaw_quat,
)
from server.sim.robots import RobotInfo
from server.sim.tasks.base import (
    FELL_OFF_Z,
    SceneHandles,
    Task,
    TaskStatus,
    Waypoint,
    register_task,
)
from server.sim.tasks.pick_place import pick_and_place_plan

CUBE_HALF = 0.02  # [m]
SHELF_CENTER = (0.40, 0.16)  # [m]
SHELF_HALF = 0.08  # [m] half side of the square board
SHELF_TOP = 0.20  # [m] height of the board's top face
SHELF_HALF_THICKNESS = 0.01  # [m]
POST_HALF = 0.01  # [m] half side of the square posts
CUBE_START_XY = (0.39, 0.16)  # [m]
BOX_CENTER = (0.40, -0.17)  # [m]
BOX_INNER_HALF = 0.08  # [m] half of the inside width
BOX_WALL_HALF_THICKNESS = 0.005  # [m]
BOX_WALL_HEIGHT = 0.06  # [m]
XY_JITTER = 0.015  # [m]
YAW_JITTER = 0.3  # [rad]

_HOVER_ABOVE = 0.06  # [m] tool centre above the cube before the grasp and while carrying
_RELEASE_Z = 0.05  # [m] tool centre at release: the cube's bottom 3 cm above the box floor

WOOD = (0.62, 0.45, 0.3, 1.0)
CARDBOARD = (0.78, 0.62, 0.42, 1.0)


@register_task
class Shelf(Task):
    """Take a cube from a raised shelf and put it in an open box on the table."""

    name = "shelf"
    description = "Take the cube from the shelf and put it in the box."
    default_robot = "gen3_lite"
    time_limit_s = 240.0
    subtask_names: ClassVar[tuple[str, ...]] = ("grasp", "off_shelf", "place")
    object_names: ClassVar[tuple[str, ...]] = ("cube",)

    def build(self, spec: mujoco.MjSpec, robot: RobotInfo) -> None:
        sx, sy = SHELF_CENTER
        add_fixture_box(
            spec,
            "shelf_board",
            pos=(sx, sy, SHELF_TOP - SHELF_HALF_THICKNESS),
            half_size=(SHELF_HALF, SHELF_HALF, SHELF_HALF_THICKNESS),
            rgba=WOOD,
        )
        post_height = SHELF_TOP - 2 * SHELF_HALF_THICKNESS
        for tag, dy in (("left", SHELF_HALF - POST_HALF), ("right", -(SHELF_HALF - POST_HALF))):
            add_fixture_box(
                spec,
                f"shelf_post_{tag}",
                pos=(sx + SHELF_HALF - POST_HALF, sy + dy, post_height / 2),
                half_size=(POST_HALF, POST_HALF, post_height / 2),
                rgba=WOOD,
            )
        bx, by = BOX_CENTER
        reach = BOX_INNER_HALF + BOX_WALL_HALF_THICKNESS  # wall centre from the box centre
        length = BOX_INNER_HALF + 2 * BOX_WALL_HALF_THICKNESS  # half length, covering the corners
        walls = [
            ("xp", (bx + reach, by), (BOX_WALL_HALF_THICKNESS, length)),
            ("xn", (bx - reach, by), (BOX_WALL_HALF_THICKNESS, length)),
            ("yp", (bx, by + reach), (BOX_INNER_HALF, BOX_WALL_HALF_THICKNESS)),
            ("yn", (bx, by - reach), (BOX_INNER_HALF, BOX_WALL_HALF_THICKNESS)),
        ]
        for tag, (x, y), (hx, hy) in walls:
            add_fixture_box(
                spec,
                f"box_wall_{tag}",
                pos=(x, y, BOX_WALL_HEIGHT / 2),
                half_size=(hx, hy, BOX_WALL_HEIGHT / 2),
                rgba=CARDBOARD,
            )
        add_free_box(
            spec,
            "cube",
            pos=(CUBE_START_XY[0], CUBE_START_XY[1], SHELF_TOP + CUBE_HALF),
            half_size=(CUBE_HALF,) * 3,
            rgba=(0.3, 0.58, 0.86, 1.0),
            mass=0.08,
        )

    def bind(self, handles: SceneHandles) -> None:
        super().bind(handles)
        m = handles.model
        self._cube_id = m.body("cube").id
        self._cube_geoms = geoms_of_bodies(m, [self._cube_id])
        self._board_geoms = frozenset({m.geom("shelf_board").id})
        self._post_geoms = frozenset({m.geom("shelf_post_left").id, m.geom("shelf_post_right").id})
        self._table_geoms = frozenset({m.geom("table").id})
        self._latch = SubtaskLatch(self.subtask_names)

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        self._latch.clear()
        x, y, yaw = jittered_pose(rng, CUBE_START_XY, xy_jitter=XY_JITTER, yaw_jitter=YAW_JITTER)
        set_free_pose(self.h.model, data, "cube", (x, y, SHELF_TOP + CUBE_HALF), yaw_quat(yaw))

    def in_box(self, data: mujoco.MjData) -> bool:
        """The cube's centre is inside the box, below the wall tops, and no pad touches it."""
        x, y, z = data.xpos[self._cube_id]
        inside = abs(x - BOX_CENTER[0]) < BOX_INNER_HALF and abs(y - BOX_CENTER[1]) < BOX_INNER_HALF
        low = -0.005 < z < BOX_WALL_HEIGHT
        return bool(inside and low and not fingers_touch(self.h, self._cube_geoms))

    def involuntary_reset(self, data: mujoco.MjData) -> str | None:
        """``collision_shelf`` (see the module docstring), else the table rules."""
        if arm_touches(self.h, self._post_geoms) or arm_touches_except_fingers(self.h, self._board_geoms):
            return "collision_shelf"
        return table_reset_reason(
            self.h, object_body_ids=[self._cube_id], table_geoms=self._table_geoms, fell_off_z=FELL_OFF_Z
        )

    def evaluate(self, data: mujoco.MjData) -> TaskStatus:
        grasped = is_grasped(self.h, self._cube_geoms)
        off_board = not touching(data, self._cube_geoms, self._board_geoms)
        success = self.in_box(data)
        subtasks = self._latch.update(
            {"grasp": grasped, "off_shelf": grasped and off_board, "place": success}
        )
        return TaskStatus(
            subtasks=subtasks,
            success=success,
            outcome=self._latch.outcome(success),
            involuntary_reset=self.involuntary_reset(data),
        )

    def expert_plan(self, data: mujoco.MjData, rng: np.random.Generator) -> list[Waypoint]:
        """Top-down grasp on the board, lift straight up, carry over the box, lower and release.

        ``rng`` moves the drop spot by up to ±1.5 cm.
        """
        x, y, z = data.xpos[self._cube_id]
        yaw = grasp_yaw(body_yaw(data, self._cube_id), ee_yaw(self.h))
        gx, gy = np.asarray(BOX_CENTER) + rng.uniform(-0.015, 0.015, size=2)
        carry_z = z + _HOVER_ABOVE
        return pick_and_place_plan(
            pick=(x, y, z),
            place=(gx, gy, _RELEASE_Z),
            rotation=top_down_rotation(yaw),
            carry_z=carry_z,
            hover_z=carry_z,
            retreat_z=carry_z,
        )
