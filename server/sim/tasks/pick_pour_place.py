"""Pick, pour and place (thesis §4.1.3, Fig. 4.6), in 3 min, and its §4.2 variant.

``pick_pour_place``: take a cup of beans from the top of a box (blue), empty it into the middle
container (red), and throw the cup into the bin in the far corner (green).

``pick_pour_return`` (:class:`PickPourReturn`), the "Pour" task of §4.2 on the Franka: "pick up a
jar, pour, and place it back on the platform": the same scene without the bin, and the cup goes
back upright on the box top.

Layout (world frame, table top z = 0, robot base at the origin facing +x), in [m]:

* the box is 12 cm square and 8 cm tall, centred at (0.42, 0.25); the cup (the one of
  :mod:`server.sim.tasks.pouring`: 5 cm across, 10 cm tall, 20 beans of 6 mm radius) stands on
  its top, moved by up to ±1 cm in x and y at each reset;
* the container is round, 15 cm across with a 5 cm rim, centred at (0.45, 0.0);
* the bin is an open box 16 cm square inside with 8 cm walls, centred at (0.46, -0.28).

Predicates (bean centres are classified by volume, see :meth:`PickPourPlace.bean_counts`):

* subtask ``grasp``: both finger pads touch the cup and its bottom is at least 2 cm above the
  box top;
* subtask ``pour``: at least half the beans (:data:`POUR_FRACTION`) are in the container;
* subtask ``place``: the cup (its centre) is inside the bin and neither finger touches it;
* outcome ``complete`` (success): grasp reached, and now the cup is in the bin and at least half
  the beans are in the container;
* the other outcomes as Fig. 4.9 of the thesis defines them: ``just_missed_pour``, "successfully
  grasped the cup but then dropped it": grasp reached, the pour not, and the fingers no longer
  hold the cup (it was dropped, thrown into the bin, or let go anywhere), the study's usual
  failure; ``partial``, "completed at most one subtask": any other episode in which a subtask was
  reached (the caption has no class for grasp and pour without the throw, which also counts as
  partial); ``failed``: no subtask was reached.

Involuntary resets: the cup's origin drops below ``FELL_OFF_Z`` ("object_fell"); a robot geom
other than the finger pads touches the table ("collision_table"); or a robot geom other than the
finger pads presses on the box, the container or the bin with a normal force above
:data:`HARD_CONTACT_N` ("collision_fixture"), the sim's stand-in for the Franka's collision reflex,
which stops the real arm when it runs into something. Brushing a fixture lightly is allowed, and
beans spilt on the table are not a reset.

Expert: a side grasp of the cup on the box, a pour into the container by rolling the wrist 115°
(as in :mod:`server.sim.tasks.pouring`), then the cup is carried over the bin and dropped from 25
cm. The heading is rehearsed per robot (-60° for the Panda, -30° for the Gen3 Lite, whose wrist
cannot reach as far to the left).
"""

from __future__ import annotations

import math
from typing import ClassVar

import mujoco
import numpy as np

from server.sim.builders import SubtaskLatch, add_fixture_box, table_reset_reason
from server.sim.robots import RobotInfo
from server.sim.tasks import _containers as containers
from server.sim.tasks.base import FELL_OFF_Z, SceneHandles, Task, TaskStatus, Waypoint, register_task
from server.sim.tasks.pouring import BEANS, CUP

BOX_CENTRE = (0.42, 0.25)  # [m]
BOX_HALF = (0.06, 0.06, 0.04)  # [m] half extents; the top is at z = 0.08
BOX_TOP = 2 * BOX_HALF[2]
CUP_JITTER = 0.01  # [m], uniform per axis
CONTAINER = containers.RoundContainer(centre=(0.45, 0.0), wall_height=0.05)
BIN = containers.SquareBin(centre=(0.46, -0.28), inner_half=0.08, wall_height=0.08)
LIFT_HEIGHT = 0.02  # [m], cup bottom above the box top for a grasp to count
POUR_FRACTION = 0.5  # of the beans, in the container for the pour to count
HARD_CONTACT_N = 20.0  # [N], normal force of a robot-fixture contact that counts as a collision
SETTLE_S = 1.5  # [s], longest the reset lets the beans settle (they usually rest within 0.6 s)

# Expert geometry, in [m] and [rad].
CARRY_HEIGHT = 0.24  # tool centre while carrying
POUR_RIM_HEIGHT = 0.17  # height of the tilted cup's rim centre
POUR_LEAD = 0.06  # rim centre short of the container's axis, along the pour
POUR_ANGLE = np.radians(-115.0)  # roll about the tool axis; negative turns the mouth to the left
DROP_HEIGHT = 0.25  # tool centre above the bin when the fingers open


@register_task
class PickPourPlace(Task):
    """Take the cup from the box, pour its beans into the container, throw the cup into the bin."""

    name = "pick_pour_place"
    description = (
        "Pick up the cup from the top of the blue box, empty its beans into the red container, "
        "and throw the cup into the green bin in the far corner."
    )
    default_robot = "panda"
    time_limit_s = 180.0
    subtask_names: ClassVar[tuple[str, ...]] = ("grasp", "pour", "place")
    outcomes: ClassVar[tuple[str, ...]] = ("complete", "just_missed_pour", "partial", "failed")
    object_names: ClassVar[tuple[str, ...]] = ("cup",)
    #: Side-grasp heading [rad] of the expert per robot name, chosen on first use.
    _headings: ClassVar[dict[str, float]] = {}
    #: Whether the scene has the bin the cup is thrown into.
    with_bin: ClassVar[bool] = True

    def build(self, spec: mujoco.MjSpec, robot: RobotInfo) -> None:
        containers.configure_physics(spec)
        add_fixture_box(
            spec, "box", pos=(*BOX_CENTRE, BOX_HALF[2]), half_size=BOX_HALF, rgba=(0.25, 0.45, 0.85, 1.0)
        )
        CONTAINER.build(spec, "container", rgba=(0.85, 0.25, 0.22, 1.0))
        if self.with_bin:
            BIN.build(spec, "bin", rgba=(0.3, 0.7, 0.35, 1.0))
        containers.add_cup(spec, "cup", geometry=CUP, grip_geoms=robot.finger_geoms)
        self.bean_names = containers.add_beans(spec, "bean_", BEANS)

    def bind(self, handles: SceneHandles) -> None:
        super().bind(handles)
        m = handles.model
        self.cup = containers.CupWithBeans(
            handles, cup="cup", bean_names=self.bean_names, geometry=CUP, beans=BEANS
        )
        self._table_geoms = frozenset({m.geom("table").id})
        fixture_bodies = {m.body("container").id} | ({m.body("bin").id} if self.with_bin else set())
        self._fixture_geoms = frozenset(
            {m.geom("box").id} | {g for g in range(m.ngeom) if m.geom_bodyid[g] in fixture_bodies}
        )
        self._latch = SubtaskLatch(self.subtask_names)
        self._force = np.zeros(6)

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        self._latch.clear()
        dx, dy = rng.uniform(-CUP_JITTER, CUP_JITTER, size=2)
        self.cup.fill(data, (BOX_CENTRE[0] + dx, BOX_CENTRE[1] + dy, BOX_TOP), rng)
        containers.settle(self.h, data, max_seconds=SETTLE_S, bodies=self.cup.body_ids)

    # ---------------------------------------------------------------------------------------------
    # Predicates.

    def cup_centre(self, data: mujoco.MjData) -> np.ndarray:
        """Centre of the cup's volume in [m], shape (3,)."""
        pos, mat = self.cup.cup_pose(data)
        return pos + mat[:, 2] * (CUP.height / 2)

    def cup_in_bin(self, data: mujoco.MjData) -> bool:
        return self.with_bin and bool(BIN.contains(self.cup_centre(data)[None, :])[0])

    def cup_placed(self, data: mujoco.MjData) -> bool:
        """Where the last subtask puts the cup: in the bin."""
        return self.cup_in_bin(data)

    def bean_counts(self, data: mujoco.MjData) -> dict[str, int]:
        """Beans in the cup, in the container, in the bin, and poured out (neither in the cup nor
        in the bin, so wherever a pour put them: the container, the table, the box)."""
        positions = self.cup.beans.positions(data)
        in_cup = self.cup.beans_in_cup(data)
        in_container = CONTAINER.contains(positions) & ~in_cup
        in_bin = (BIN.contains(positions) if self.with_bin else np.zeros(len(positions), dtype=bool)) & ~in_cup
        poured = ~in_cup & ~in_bin
        return {
            "beans_in_cup": int(in_cup.sum()),
            "beans_in_container": int(in_container.sum()),
            "beans_in_bin": int(in_bin.sum()),
            "beans_poured_out": int(poured.sum()),
        }

    def hard_fixture_contact(self, data: mujoco.MjData) -> bool:
        """A robot geom other than the finger pads presses on a fixture harder than the threshold."""
        m, h = self.h.model, self.h
        for i in range(data.ncon):
            g1, g2 = data.contact.geom[i]
            for robot_geom, other in ((g1, g2), (g2, g1)):
                if (
                    other in self._fixture_geoms
                    and m.geom_bodyid[robot_geom] in h.arm_body_ids
                    and robot_geom not in h.finger_geom_ids
                ):
                    mujoco.mj_contactForce(m, data, i, self._force)
                    if self._force[0] > HARD_CONTACT_N:
                        return True
        return False

    def evaluate(self, data: mujoco.MjData) -> TaskStatus:
        counts = self.bean_counts(data)
        cup_pos, _ = self.cup.cup_pose(data)
        needed = math.ceil(POUR_FRACTION * self.cup.count)
        grasp_now = self.cup.grasped() and cup_pos[2] > BOX_TOP + LIFT_HEIGHT
        poured_now = counts["beans_in_container"] >= needed
        placed_now = self._latch.flags["grasp"] and self.cup_placed(data) and not self.cup.touched_by_fingers()
        subtasks = self._latch.update({"grasp": grasp_now, "pour": poured_now, "place": placed_now})
        grasped = subtasks["grasp"]
        success = grasped and placed_now and poured_now
        if success:
            outcome = "complete"
        elif grasped and not subtasks["pour"] and not self.cup.grasped():
            outcome = "just_missed_pour"
        else:
            outcome = self._latch.outcome(False)
        reason = table_reset_reason(
            self.h, object_body_ids=[self.cup.cup_id], table_geoms=self._table_geoms, fell_off_z=FELL_OFF_Z
        )
        if reason is None and self.hard_fixture_contact(data):
            reason = "collision_fixture"
        metrics = {key: float(value) for key, value in counts.items()}
        metrics["beans_total"] = float(self.cup.count)
        return TaskStatus(
            subtasks=subtasks, success=success, outcome=outcome, involuntary_reset=reason, metrics=metrics
        )

    # ---------------------------------------------------------------------------------------------
    # Scripted expert.

    def expert_plan(self, data: mujoco.MjData, rng: np.random.Generator) -> list[Waypoint]:
        """Side grasp of the cup on the box, lift, pour into the container by rolling the wrist,
        roll back, carry over the bin and open the fingers, rise. ``rng`` varies the pour angle
        and the drop point slightly; the grasp heading is :meth:`heading`'s.
        """
        cup_pos, here, current, angle = containers.pour_start(self.cup, self.h, data, rng, POUR_ANGLE)
        drop = np.array([*BIN.centre, DROP_HEIGHT]) + np.append(rng.uniform(-0.01, 0.01, 2), 0.0)
        return self._plan(cup_pos, here, current, heading=self.heading(), angle=angle, drop=drop)

    def heading(self) -> float:
        """The side-grasp heading [rad] the expert uses on this scene's robot (see
        :meth:`server.sim.tasks.pouring.Pouring.heading`)."""
        def nominal(heading: float, here: np.ndarray, current: np.ndarray) -> list[Waypoint]:
            cup_pos, drop = np.array([*BOX_CENTRE, BOX_TOP]), np.array([*BIN.centre, DROP_HEIGHT])
            return self._plan(cup_pos, here, current, heading=heading, angle=POUR_ANGLE, drop=drop)

        avoid = self._table_geoms | self._fixture_geoms
        return containers.robot_heading(self._headings, self.h, nominal, avoid_geoms=avoid)

    def _plan(
        self,
        cup_pos: np.ndarray,
        here: np.ndarray,
        current: np.ndarray,
        *,
        heading: float,
        angle: float,
        drop: np.ndarray,
    ) -> list[Waypoint]:
        pour_target = np.array([*CONTAINER.centre, POUR_RIM_HEIGHT])
        return containers.grasp_and_pour_plan(
            cup_pos, here, current, heading=heading, angle=angle, geometry=CUP, pour_target=pour_target,
            carry_height=CARRY_HEIGHT, lead=POUR_LEAD,
        ) + self._finish_plan(heading, drop)

    def _finish_plan(self, heading: float, drop: np.ndarray) -> list[Waypoint]:
        """After the pour: carry the cup over the bin, open the fingers from ``drop``, rise."""
        rot = containers.side_grasp_rotation(heading)
        over_bin = np.array([drop[0], drop[1], CARRY_HEIGHT])
        return [
            Waypoint(over_bin, rot, gripper=1.0, tolerance_m=0.015, max_speed=0.25),
            Waypoint(drop, rot, gripper=1.0, tolerance_m=0.01, max_speed=0.15),
            Waypoint(drop, rot, gripper=0.0, hold_s=0.6, tolerance_m=0.02, max_speed=0.05),
            Waypoint(drop + [0.0, 0.0, 0.06], rot, gripper=0.0, tolerance_m=0.02, max_speed=0.2),
        ]


#: The cup counts as back on the platform with its centre this close to the box's axis [m], its
#: bottom this close to the box top [m] and its axis this close to vertical (cosine).
PLATFORM_TOLERANCE = 0.05
PLATFORM_Z_TOLERANCE = 0.01
PLATFORM_UPRIGHT_COS = 0.9


@register_task
class PickPourReturn(PickPourPlace):
    """Thesis §4.2's Pour: "pick up a jar, pour, and place it back on the platform".

    The scene of :class:`PickPourPlace` without the bin; the last subtask ``place`` is the cup
    standing upright on the box top again (within :data:`PLATFORM_TOLERANCE` of its axis) and let
    go. Outcomes and involuntary resets as in pick_pour_place; the expert sets the cup down where
    it picked it up.
    """

    name = "pick_pour_return"
    description = (
        "Pick up the cup from the top of the blue box, empty its beans into the red container, "
        "and put the cup back on the box."
    )
    with_bin: ClassVar[bool] = False
    _headings: ClassVar[dict[str, float]] = {}

    def cup_placed(self, data: mujoco.MjData) -> bool:
        pos, _ = self.cup.cup_pose(data)
        return (
            math.hypot(pos[0] - BOX_CENTRE[0], pos[1] - BOX_CENTRE[1]) < PLATFORM_TOLERANCE
            and abs(pos[2] - BOX_TOP) < PLATFORM_Z_TOLERANCE
            and self.cup.upright_cos(data) > PLATFORM_UPRIGHT_COS
        )

    def _finish_plan(self, heading: float, drop: np.ndarray) -> list[Waypoint]:
        """After the pour: set the cup down on the box top where it stood, let go, back out, rise."""
        return containers.place_cup_plan(np.array([*BOX_CENTRE, BOX_TOP]), heading=heading, carry_height=CARRY_HEIGHT)
