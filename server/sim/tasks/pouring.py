"""Pouring (thesis §4.1.2): pick up a cup of beans, pour them into a bowl, put the cup back, in 2 min.

Layout (world frame, table top z = 0, robot base at the origin facing +x), in [m]:

* the cup (5 cm across the flats, 10 cm tall, 12 thin walls and a bottom, 60 g) starts on its
  spot, a grey disc at (0.45, -0.12); each reset moves it by up to ±1 cm in x and y;
* 20 beans (spheres of 6 mm radius, 2 g each) start close-packed inside it with a seeded jitter,
  and the reset steps the physics until they are at rest (about 0.5 s, at most 1.5 s), so every
  episode starts still and the same seed gives the same start;
* the bowl (15 cm across, 3.5 cm tall rim, the table is its floor) stands at (0.45, 0.14).

Predicates:

* ``beans_in_bowl`` counts beans whose centre is inside the bowl's inner radius and below its rim
  (+1 cm), and not inside the cup (a cup lowered into the bowl does not count its own beans);
* subtask ``grasp``: both finger pads touch the cup and its bottom is at least 2 cm off the table;
* subtask ``pour``: at least one bean has landed in the bowl;
* subtask ``place``: after a grasp, the cup stands upright (axis within 15° of vertical) on the
  table with its centre within 3 cm of the spot, and neither finger touches it any more;
* success: ``place`` holds now and at least half the beans (:data:`SUCCESS_FRACTION`) are in the bowl.

Involuntary resets: the cup's origin drops below ``FELL_OFF_Z`` ("object_fell"), or a robot geom
other than the finger pads touches the table ("collision_table"). Beans spilt on the table are not
a reset; ``beans_spilt`` counts the beans in neither the cup nor the bowl.

Only the cup is logged per tick (:attr:`Pouring.object_names`); the bean counts are metrics.

Expert: the gripper turns horizontal and pinches the cup by two opposite walls (a side grasp), lifts
it, carries it beside the bowl and rolls the wrist by 115° (in three steps) so the beans run out of
the rim into the bowl, rolls back, sets the cup down on its spot, opens and backs away. The
approach heading is the first of :data:`~server.sim.tasks._containers.CANDIDATE_HEADINGS` that the
robot can follow without touching the table or the bowl, found by a kinematic rehearsal of the
plan (-60° for both built-in arms).
"""

from __future__ import annotations

import math
from typing import ClassVar

import mujoco
import numpy as np

from server.sim.builders import SubtaskLatch, add_marker, table_reset_reason
from server.sim.robots import RobotInfo
from server.sim.tasks import _containers as containers
from server.sim.tasks.base import FELL_OFF_Z, SceneHandles, Task, TaskStatus, Waypoint, register_task

CUP = containers.CupGeometry(height=0.10)
BEANS = containers.BeanSpec(count=20)
CUP_SPOT = (0.45, -0.12)  # [m]
CUP_JITTER = 0.01  # [m], uniform per axis
BOWL = containers.RoundContainer(centre=(0.45, 0.14))
SPOT_TOLERANCE = 0.03  # [m], cup centre to spot centre, horizontal
UPRIGHT_COS = float(np.cos(np.radians(15.0)))
ON_TABLE_Z = 0.01  # [m], cup origin at most this high for the cup to stand on the table
LIFT_HEIGHT = 0.02  # [m], cup bottom above the table for a grasp to count
SUCCESS_FRACTION = 0.5  # of the beans, in the bowl
SETTLE_S = 1.5  # [s], longest the reset lets the beans settle (they usually rest within 0.6 s)

# Expert geometry, in [m] and [rad].
CARRY_HEIGHT = 0.20  # tool centre while carrying
POUR_RIM_HEIGHT = 0.15  # height of the tilted cup's rim centre
POUR_LEAD = 0.055  # rim centre short of the bowl's axis, along the pour
POUR_ANGLE = np.radians(-115.0)  # roll about the tool axis; negative turns the mouth to the left


@register_task
class Pouring(Task):
    """Pick up a cup of beans, pour the beans into the bowl and put the cup back on its spot."""

    name = "pouring"
    description = (
        "Pick up the cup of beans, pour the beans into the bowl, and put the cup back on its spot."
    )
    default_robot = "panda"
    time_limit_s = 120.0
    subtask_names: ClassVar[tuple[str, ...]] = ("grasp", "pour", "place")
    outcomes: ClassVar[tuple[str, ...]] = ("complete", "partial", "failed")
    object_names: ClassVar[tuple[str, ...]] = ("cup",)
    #: Side-grasp heading [rad] of the expert per robot name, chosen on first use.
    _headings: ClassVar[dict[str, float]] = {}

    def build(self, spec: mujoco.MjSpec, robot: RobotInfo) -> None:
        containers.configure_physics(spec)
        add_marker(
            spec,
            "cup_spot",
            pos=(*CUP_SPOT, 0.0005),
            half_size=(0.035, 0.0005, 0),
            rgba=(0.35, 0.37, 0.4, 1.0),
            geom_type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        )
        BOWL.build(spec, "bowl", rgba=(0.85, 0.3, 0.25, 1.0))
        containers.add_cup(spec, "cup", geometry=CUP, grip_geoms=robot.finger_geoms)
        self.bean_names = containers.add_beans(spec, "bean_", BEANS)

    def bind(self, handles: SceneHandles) -> None:
        super().bind(handles)
        self.cup = containers.CupWithBeans(
            handles, cup="cup", bean_names=self.bean_names, geometry=CUP, beans=BEANS
        )
        m = handles.model
        self._table_geoms = frozenset({m.geom("table").id})
        self._avoid_geoms = self._table_geoms | frozenset(
            g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body("bowl").id
        )
        self._latch = SubtaskLatch(self.subtask_names)

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        self._latch.clear()
        dx, dy = rng.uniform(-CUP_JITTER, CUP_JITTER, size=2)
        self.cup.fill(data, (CUP_SPOT[0] + dx, CUP_SPOT[1] + dy, 0.0), rng)
        containers.settle(self.h, data, max_seconds=SETTLE_S, bodies=self.cup.body_ids)

    def bean_counts(self, data: mujoco.MjData) -> dict[str, int]:
        """Beans in the cup, in the bowl (and not in the cup) and elsewhere."""
        positions = self.cup.beans.positions(data)
        in_cup = self.cup.beans_in_cup(data)
        in_bowl = BOWL.contains(positions) & ~in_cup
        return {
            "beans_in_cup": int(in_cup.sum()),
            "beans_in_bowl": int(in_bowl.sum()),
            "beans_spilt": int((~in_cup & ~in_bowl).sum()),
        }

    def evaluate(self, data: mujoco.MjData) -> TaskStatus:
        counts = self.bean_counts(data)
        cup_pos, _ = self.cup.cup_pose(data)
        grasp_now = self.cup.grasped() and cup_pos[2] > LIFT_HEIGHT
        on_spot = (
            math.hypot(cup_pos[0] - CUP_SPOT[0], cup_pos[1] - CUP_SPOT[1]) < SPOT_TOLERANCE
            and cup_pos[2] < ON_TABLE_Z
            and self.cup.upright_cos(data) > UPRIGHT_COS
        )
        place_now = self._latch.flags["grasp"] and on_spot and not self.cup.touched_by_fingers()
        subtasks = self._latch.update(
            {"grasp": grasp_now, "pour": counts["beans_in_bowl"] >= 1, "place": place_now}
        )
        needed = math.ceil(SUCCESS_FRACTION * self.cup.count)
        success = place_now and counts["beans_in_bowl"] >= needed
        reason = table_reset_reason(
            self.h, object_body_ids=[self.cup.cup_id], table_geoms=self._table_geoms, fell_off_z=FELL_OFF_Z
        )
        metrics = {key: float(value) for key, value in counts.items()}
        metrics["beans_total"] = float(self.cup.count)
        return TaskStatus(
            subtasks=subtasks,
            success=success,
            outcome=self._latch.outcome(success),
            involuntary_reset=reason,
            metrics=metrics,
        )

    def expert_plan(self, data: mujoco.MjData, rng: np.random.Generator) -> list[Waypoint]:
        """Side grasp, lift, carry beside the bowl, roll the wrist 115° to pour, roll back, set the
        cup down on its spot, open, back off and rise. ``rng`` varies the pour angle slightly; the
        grasp heading is :meth:`heading`'s.
        """
        cup_pos, here, current, angle = containers.pour_start(self.cup, self.h, data, rng, POUR_ANGLE)
        return self._plan(cup_pos, here, current, heading=self.heading(), angle=angle)

    def heading(self) -> float:
        """The side-grasp heading [rad] the expert uses on this scene's robot: the first of
        :data:`~server.sim.tasks._containers.CANDIDATE_HEADINGS` whose plan the robot can follow
        (rehearsed once per robot and process, from the nominal cup position)."""
        def nominal(heading: float, here: np.ndarray, current: np.ndarray) -> list[Waypoint]:
            return self._plan(np.array([*CUP_SPOT, 0.0]), here, current, heading=heading, angle=POUR_ANGLE)

        return containers.robot_heading(self._headings, self.h, nominal, avoid_geoms=self._avoid_geoms)

    def _plan(
        self, cup_pos: np.ndarray, here: np.ndarray, current: np.ndarray, *, heading: float, angle: float
    ) -> list[Waypoint]:
        pour_target = np.array([*BOWL.centre, POUR_RIM_HEIGHT])
        return containers.grasp_and_pour_plan(
            cup_pos, here, current, heading=heading, angle=angle, geometry=CUP, pour_target=pour_target,
            carry_height=CARRY_HEIGHT, lead=POUR_LEAD,
        ) + containers.place_cup_plan(np.array([*CUP_SPOT, 0.0]), heading=heading, carry_height=CARRY_HEIGHT)
