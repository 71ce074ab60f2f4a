"""Practice (thesis §4.2): pick three blocks and place them in a marked target area, in 3 min.

The thesis's practice block is a held-out task (block pick and place) that the main study does not
use, so participants learn the joystick, the gripper trigger and mode switching before the trials.

Layout (world frame, table top z = 0, robot base at the origin facing +x), in [m]:

* three 4 cm cubes start at (0.32, -0.15), (0.42, -0.22) and (0.44, -0.10), each moved by up to
  ±1.5 cm in x and y and turned by up to ±0.3 rad at reset;
* the target area is the rectangle x ∈ [0.30, 0.50], y ∈ [0.11, 0.23], drawn as a green outline.

Everything stays within 0.49 m of the base, where the Gen3 Lite (760 mm reach) can still point its
gripper straight down at table height.

A block is *placed* when its centre is inside the target area, no finger pad touches it, and it rests
low (on the table or on one other block). Subtasks: ``grasp`` (any block held in both pads), then
``placed_1`` .. ``placed_3`` (at least k blocks placed); they latch until the next reset. Success is
all three placed at once. Involuntary resets: ``object_fell`` and ``collision_table``, as in every
table task.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from server.sim.builders import add_outline, fingers_touch, is_grasped
from server.sim.robots import RobotInfo
from server.sim.tasks._table_objects import TableObjectsTask, add_block
from server.sim.tasks.base import TaskStatus, Waypoint, register_task
from server.sim.tasks.pick_place import pick_and_place_plan

BLOCK_HALF = 0.02  # [m]
TARGET_CENTER = (0.40, 0.17)  # [m]
TARGET_HALF = (0.10, 0.06)  # [m] half extents of the target area in x and y
XY_JITTER = 0.015  # [m]
YAW_JITTER = 0.3  # [rad]

# name, nominal start (x, y), where the expert puts it in the target area (x, y), colour.
BLOCKS: tuple[tuple[str, tuple[float, float], tuple[float, float], tuple[float, ...]], ...] = (
    ("block_1", (0.32, -0.15), (0.34, 0.17), (0.88, 0.33, 0.3, 1.0)),
    ("block_2", (0.42, -0.22), (0.40, 0.17), (0.97, 0.75, 0.25, 1.0)),
    ("block_3", (0.44, -0.10), (0.46, 0.15), (0.3, 0.6, 0.86, 1.0)),
)

_HOVER_Z = 0.10  # [m] tool centre height above a block before the grasp
_CARRY_Z = 0.09  # [m] tool centre height while carrying (block bottom 7 cm above the table)


@register_task
class PracticeBlocks(TableObjectsTask):
    """Pick three blocks and place them in the target area."""

    name = "practice_blocks"
    description = "Practice: pick up the three blocks and put them inside the green area."
    default_robot = "panda"
    time_limit_s = 180.0
    subtask_names: ClassVar[tuple[str, ...]] = ("grasp", "placed_1", "placed_2", "placed_3")
    object_names: ClassVar[tuple[str, ...]] = tuple(block[0] for block in BLOCKS)

    def build(self, spec: mujoco.MjSpec, robot: RobotInfo) -> None:
        add_outline(
            spec, "target_area", center=TARGET_CENTER, half_extent=TARGET_HALF, rgba=(0.3, 0.72, 0.42, 1.0)
        )
        for name, (x, y), _, rgba in BLOCKS:
            add_block(spec, name, center=(x, y, BLOCK_HALF), half=BLOCK_HALF, rgba=rgba)

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        starts = [(name, xy, BLOCK_HALF) for name, xy, _, _ in BLOCKS]
        self.place_objects(data, rng, starts, xy_jitter=XY_JITTER, yaw_jitter=YAW_JITTER)

    def placed(self, data: mujoco.MjData) -> list[bool]:
        """Per block: centre inside the target area, released, resting at most one block high."""
        cx, cy = TARGET_CENTER
        hx, hy = TARGET_HALF
        flags = []
        for body_id, geoms in zip(self._object_ids, self._object_geoms):
            x, y, z = data.xpos[body_id]
            inside = abs(x - cx) <= hx and abs(y - cy) <= hy
            low = z < 3 * BLOCK_HALF + 0.005
            flags.append(bool(inside and low and not fingers_touch(self.h, geoms)))
        return flags

    def evaluate(self, data: mujoco.MjData) -> TaskStatus:
        n_placed = sum(self.placed(data))
        grasped = any(is_grasped(self.h, geoms) for geoms in self._object_geoms)
        current = {"grasp": grasped}
        current.update({f"placed_{k}": n_placed >= k for k in range(1, len(BLOCKS) + 1)})
        success = n_placed == len(BLOCKS)
        return self.latched_status(
            current, success=success, involuntary_reset=self.table_rules(), metrics={"blocks_placed": float(n_placed)}
        )

    def expert_plan(self, data: mujoco.MjData, rng: np.random.Generator) -> list[Waypoint]:
        """Each block in turn: top-down grasp aligned with its faces, carry, set it on its spot.

        ``rng`` moves each drop spot by up to ±4 mm.
        """
        plan: list[Waypoint] = []
        for body_id, (_, _, spot, _) in zip(self._object_ids, BLOCKS):
            (x, y, _), rotation = self.top_down_grasp(data, body_id)
            sx, sy = np.asarray(spot) + rng.uniform(-0.004, 0.004, size=2)
            plan += pick_and_place_plan(
                pick=(x, y, BLOCK_HALF),
                place=(sx, sy, BLOCK_HALF + 0.004),
                rotation=rotation,
                carry_z=_CARRY_Z,
                hover_z=_HOVER_Z,
            )
        return plan
