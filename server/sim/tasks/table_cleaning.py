"""Table cleaning (thesis §4.1.1): push five small objects out of a marked boundary in 60 s.

Layout (world frame, table top z = 0, robot base at the origin facing +x), in [m]:

* the boundary is the rectangle x ∈ [0.28, 0.48], y ∈ [-0.13, 0.13], drawn as a dark outline
  just outside it;
* five items start inside it: cubes (3 cm) at (0.32, ±0.06) and (0.38, 0.0), pucks (3.4 cm across,
  2.4 cm tall) at (0.44, ±0.06); each is moved by up to ±1 cm in x and y and turned by up to ±0.3 rad
  at reset.

An item is *cleared* when the whole of it is outside the boundary, which we take as its centre lying
outside the rectangle grown by the item's half-width (1.5 cm / 1.7 cm), while it is still on the table.
Subtask ``cleared_k`` holds once at least k items are cleared at the same time, and stays reached until
the next reset; the metric ``objects_cleared`` is the current count. The task succeeds when all five
are cleared at once. Involuntary resets: ``object_fell`` and ``collision_table`` (a robot geom other
than the finger pads on the table; the pads may skim it while pushing).

The items slide with a friction of 0.4 (their friction overrides the table's): with the table's 1.0
a pushed 3 cm cube tips over its leading edge instead of sliding.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from server.sim.builders import (
    add_free_box,
    add_free_cylinder,
    SubtaskLatch,
    add_outline,
    ee_yaw,
    geoms_of_bodies,
    jittered_pose,
    set_free_pose,
    table_reset_reason,
    top_down_rotation,
    yaw_quat,
)
from server.sim.robots import RobotInfo
from server.sim.tasks.base import (
    FELL_OFF_Z,
    TABLE_X,
    TABLE_Y,
    SceneHandles,
    Task,
    TaskStatus,
    Waypoint,
    register_task,
)

BOUNDARY_CENTER = (0.38, 0.0)  # [m]
BOUNDARY_HALF = (0.10, 0.13)  # [m] half extents of the marked rectangle in x and y
CUBE_HALF = 0.015  # [m]
PUCK_RADIUS, PUCK_HALF_HEIGHT = 0.017, 0.012  # [m]
ITEM_FRICTION = (0.4, 0.005, 0.0001)  # sliding, torsional, rolling
XY_JITTER = 0.01  # [m]
YAW_JITTER = 0.3  # [rad]

# name, shape, nominal (x, y), push direction along y (+1 or -1), colour.
ITEMS: tuple[tuple[str, str, tuple[float, float], float, tuple[float, ...]], ...] = (
    ("item_1", "cube", (0.32, 0.06), 1.0, (0.90, 0.36, 0.32, 1.0)),
    ("item_2", "puck", (0.44, 0.06), 1.0, (0.98, 0.72, 0.25, 1.0)),
    ("item_3", "cube", (0.32, -0.06), -1.0, (0.35, 0.66, 0.85, 1.0)),
    ("item_4", "puck", (0.44, -0.06), -1.0, (0.47, 0.75, 0.45, 1.0)),
    ("item_5", "cube", (0.38, 0.0), 1.0, (0.68, 0.49, 0.82, 1.0)),
)

# Expert pushing geometry, in [m].
_PUSH_Z = 0.012  # tool centre height while pushing: pads just clear of the table
_HOVER_Z = 0.08  # travel height between pushes, well above every item
_PUSHER_HALF = 0.011  # half-width of a finger pad along the push direction
_RUN_UP = 0.025  # gap between the pusher and the item before the push starts
_PUSH_TO = 0.20  # |y| of the item centre at the end of the push (boundary edge is 0.13)


def _item_half_width(shape: str) -> float:
    return CUBE_HALF if shape == "cube" else PUCK_RADIUS


def _item_half_height(shape: str) -> float:
    return CUBE_HALF if shape == "cube" else PUCK_HALF_HEIGHT


@register_task
class TableCleaning(Task):
    """Push five small objects out of a marked boundary on the table."""

    name = "table_cleaning"
    description = "Push the five small objects out of the marked boundary on the table."
    default_robot = "panda"
    time_limit_s = 60.0
    subtask_names: ClassVar[tuple[str, ...]] = tuple(f"cleared_{k}" for k in range(1, len(ITEMS) + 1))
    object_names: ClassVar[tuple[str, ...]] = tuple(item[0] for item in ITEMS)

    def build(self, spec: mujoco.MjSpec, robot: RobotInfo) -> None:
        add_outline(
            spec,
            "boundary",
            center=BOUNDARY_CENTER,
            half_extent=BOUNDARY_HALF,
            rgba=(0.18, 0.2, 0.24, 1.0),
            line_width=0.01,
        )
        for name, shape, (x, y), _, rgba in ITEMS:
            if shape == "cube":
                body = add_free_box(
                    spec,
                    name,
                    pos=(x, y, CUBE_HALF),
                    half_size=(CUBE_HALF,) * 3,
                    rgba=rgba,
                    mass=0.05,
                    friction=ITEM_FRICTION,
                )
            else:
                body = add_free_cylinder(
                    spec,
                    name,
                    pos=(x, y, PUCK_HALF_HEIGHT),
                    radius=PUCK_RADIUS,
                    half_height=PUCK_HALF_HEIGHT,
                    rgba=rgba,
                    mass=0.05,
                    friction=ITEM_FRICTION,
                )
            # The item's friction wins over the table's (1.0): with a sliding friction of 1 a 3 cm
            # cube pushed on its face tips over instead of sliding.
            body.geoms[0].priority = 1

    def bind(self, handles: SceneHandles) -> None:
        super().bind(handles)
        m = handles.model
        self._item_ids = [m.body(name).id for name in self.object_names]
        self._item_geoms = geoms_of_bodies(m, self._item_ids)
        self._table_geoms = frozenset({m.geom("table").id})
        self._latch = SubtaskLatch(self.subtask_names)

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        self._latch.clear()
        for name, shape, xy, _, _ in ITEMS:
            x, y, yaw = jittered_pose(rng, xy, xy_jitter=XY_JITTER, yaw_jitter=YAW_JITTER)
            set_free_pose(self.h.model, data, name, (x, y, _item_half_height(shape)), yaw_quat(yaw))

    def cleared(self, data: mujoco.MjData) -> list[bool]:
        """Per item (in :attr:`object_names` order): wholly outside the boundary and on the table."""
        cx, cy = BOUNDARY_CENTER
        hx, hy = BOUNDARY_HALF
        flags = []
        for body_id, (_, shape, _, _, _) in zip(self._item_ids, ITEMS):
            x, y, z = data.xpos[body_id]
            half = _item_half_width(shape)
            outside = abs(x - cx) > hx + half or abs(y - cy) > hy + half
            on_table = z > -0.005 and TABLE_X[0] < x < TABLE_X[1] and TABLE_Y[0] < y < TABLE_Y[1]
            flags.append(bool(outside and on_table))
        return flags

    def evaluate(self, data: mujoco.MjData) -> TaskStatus:
        n_cleared = sum(self.cleared(data))
        subtasks = self._latch.update(
            {name: n_cleared >= k for k, name in enumerate(self.subtask_names, start=1)}
        )
        success = n_cleared == len(ITEMS)
        outcome = self._latch.outcome(success)
        reason = table_reset_reason(
            self.h, object_body_ids=self._item_ids, table_geoms=self._table_geoms, fell_off_z=FELL_OFF_Z
        )
        return TaskStatus(
            subtasks=subtasks,
            success=success,
            outcome=outcome,
            involuntary_reset=reason,
            metrics={"objects_cleared": float(n_cleared)},
        )

    def expert_plan(self, data: mujoco.MjData, rng: np.random.Generator) -> list[Waypoint]:
        """Closed gripper pointing down; for each item: hover behind it, drop to just above the
        table, push it along ±y past the boundary, rise. ``rng`` varies the run-up slightly.

        The tool is turned a quarter turn from its home heading so the fingers close across the push
        direction: the push then loads the pads sideways, not along their sliding axis.
        """
        rot = top_down_rotation(ee_yaw(self.h) + np.pi / 2)
        plan: list[Waypoint] = []
        for body_id, (_, shape, _, direction, _) in zip(self._item_ids, ITEMS):
            x, y, _ = data.xpos[body_id]
            half = _item_half_width(shape)
            offset = half + _PUSHER_HALF
            start_y = y - direction * (offset + _RUN_UP + rng.uniform(0.0, 0.005))
            end_y = direction * _PUSH_TO - direction * offset
            plan += [
                Waypoint(np.array([x, start_y, _HOVER_Z]), rot, gripper=1.0, max_speed=0.35),
                Waypoint(np.array([x, start_y, _PUSH_Z]), rot, gripper=1.0, tolerance_m=0.006, max_speed=0.2),
                Waypoint(np.array([x, end_y, _PUSH_Z]), rot, gripper=1.0, tolerance_m=0.008, max_speed=0.12),
                Waypoint(np.array([x, end_y, _HOVER_Z]), rot, gripper=1.0, max_speed=0.3),
            ]
        return plan
