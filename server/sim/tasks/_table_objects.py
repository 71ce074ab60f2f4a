"""What the tasks with free objects on the table share: binding, reset, status and the top-down grasp.

:class:`TableObjectsTask` binds its :attr:`~server.sim.tasks.base.Task.object_names` (body ids and
geoms), the table and a subtask latch; it resets the objects to jittered poses, reports a latched
:class:`~server.sim.tasks.base.TaskStatus` and applies the table rules (``object_fell``,
``collision_table``). The pick-and-place tasks (pick and place, practice blocks, barrier, shelf)
derive from it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import mujoco
import numpy as np

from server.sim.builders import (
    SubtaskLatch,
    add_free_box,
    body_yaw,
    ee_yaw,
    geoms_of_bodies,
    grasp_yaw,
    jittered_pose,
    set_free_pose,
    table_reset_reason,
    top_down_rotation,
    yaw_quat,
)
from server.sim.tasks.base import FELL_OFF_Z, SceneHandles, Task, TaskStatus

BLOCK_MASS = 0.08  # [kg] of every 4 cm cube


def add_block(spec: mujoco.MjSpec, name: str, *, center: tuple[float, float, float], half: float,
              rgba: tuple[float, ...]) -> None:
    """A free cube of half side ``half`` [m] centred at ``center`` [m], of :data:`BLOCK_MASS`."""
    add_free_box(spec, name, pos=center, half_size=(half,) * 3, rgba=rgba, mass=BLOCK_MASS)


class TableObjectsTask(Task):
    """A task whose :attr:`object_names` are free bodies on the table.

    After :meth:`bind`: ``_object_ids`` (body ids, in :attr:`object_names` order), ``_object_geoms``
    (each body's geoms), ``_table_geoms`` and ``_latch`` (over :attr:`subtask_names`).
    """

    def bind(self, handles: SceneHandles) -> None:
        super().bind(handles)
        m = handles.model
        self._object_ids = [m.body(name).id for name in self.object_names]
        self._object_geoms = [geoms_of_bodies(m, [body_id]) for body_id in self._object_ids]
        self._table_geoms = frozenset({m.geom("table").id})
        self._latch = SubtaskLatch(self.subtask_names)

    def place_objects(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator,
        starts: Iterable[tuple[str, tuple[float, float], float]],
        *,
        xy_jitter: float,
        yaw_jitter: float,
    ) -> None:
        """Clear the latch and put each (name, nominal (x, y) [m], centre height [m]) at a jittered
        pose (up to ``xy_jitter`` [m] per axis and ``yaw_jitter`` [rad]), in order."""
        self._latch.clear()
        for name, xy, z in starts:
            x, y, yaw = jittered_pose(rng, xy, xy_jitter=xy_jitter, yaw_jitter=yaw_jitter)
            set_free_pose(self.h.model, data, name, (x, y, z), yaw_quat(yaw))

    def table_rules(self) -> str | None:
        """``object_fell`` or ``collision_table`` for the objects, else None."""
        return table_reset_reason(
            self.h, object_body_ids=self._object_ids, table_geoms=self._table_geoms, fell_off_z=FELL_OFF_Z
        )

    def latched_status(
        self,
        current: Mapping[str, bool],
        *,
        success: bool,
        involuntary_reset: str | None,
        metrics: Mapping[str, float] | None = None,
    ) -> TaskStatus:
        """The status with the subtasks reached now (``current``) latched until the next reset."""
        subtasks = self._latch.update(dict(current))
        return TaskStatus(
            subtasks=subtasks,
            success=success,
            outcome=self._latch.outcome(success),
            involuntary_reset=involuntary_reset,
            **({"metrics": dict(metrics)} if metrics is not None else {}),
        )

    def top_down_grasp(self, data: mujoco.MjData, body_id: int) -> tuple[np.ndarray, np.ndarray]:
        """A block's centre (3,) [m] and the top-down tool rotation (3, 3) aligned with its faces."""
        yaw = grasp_yaw(body_yaw(data, body_id), ee_yaw(self.h))
        return data.xpos[body_id].copy(), top_down_rotation(yaw)
