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

from server.sim.builders import add_fixture_box, arm_touches, arm_touches_except_fingers, fingers_touch, is_grasped, touching
from server.sim.robots import RobotInfo
from server.sim.tasks._table_objects import TableObjectsTask, add_block
from server.sim.tasks.base import SceneHandles, TaskStatus, Waypoint, register_task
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
class Shelf(TableObjectsTask):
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
        add_block(spec, "cube", center=(*CUBE_START_XY, SHELF_TOP + CUBE_HALF), half=CUBE_HALF, rgba=(0.3, 0.58, 0.86, 1.0))

    def bind(self, handles: SceneHandles) -> None:
        super().bind(handles)
        m = handles.model
        [self._cube_id], [self._cube_geoms] = self._object_ids, self._object_geoms
        self._board_geoms = frozenset({m.geom("shelf_board").id})
        self._post_geoms = frozenset({m.geom("shelf_post_left").id, m.geom("shelf_post_right").id})

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        start = [("cube", CUBE_START_XY, SHELF_TOP + CUBE_HALF)]
        self.place_objects(data, rng, start, xy_jitter=XY_JITTER, yaw_jitter=YAW_JITTER)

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
        return self.table_rules()

    def evaluate(self, data: mujoco.MjData) -> TaskStatus:
        grasped = is_grasped(self.h, self._cube_geoms)
        off_board = not touching(data, self._cube_geoms, self._board_geoms)
        success = self.in_box(data)
        return self.latched_status(
            {"grasp": grasped, "off_shelf": grasped and off_board, "place": success},
            success=success,
            involuntary_reset=self.involuntary_reset(data),
        )

    def expert_plan(self, data: mujoco.MjData, rng: np.random.Generator) -> list[Waypoint]:
        """Top-down grasp on the board, lift straight up, carry over the box, lower and release.

        ``rng`` moves the drop spot by up to ±1.5 cm.
        """
        (x, y, z), rotation = self.top_down_grasp(data, self._cube_id)
        gx, gy = np.asarray(BOX_CENTER) + rng.uniform(-0.015, 0.015, size=2)
        carry_z = z + _HOVER_ABOVE
        return pick_and_place_plan(
            pick=(x, y, z),
            place=(gx, gy, _RELEASE_Z),
            rotation=rotation,
            carry_z=carry_z,
            hover_z=carry_z,
            retreat_z=carry_z,
        )
