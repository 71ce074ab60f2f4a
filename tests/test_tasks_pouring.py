"""The pouring tasks: beans, bean counting, outcomes, involuntary resets, seeded resets, the expert."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from server.sim.builders import set_free_pose, touching
from server.sim.ik import DifferentialIK
from server.sim.scene import Scene
from server.sim.servo import rotation_error
from server.sim.tasks import _containers as containers
from server.sim.tasks import pick_pour_place as ppp
from server.sim.tasks import pouring
from server.sim.tasks.base import Waypoint

TASKS = ("pouring", "pick_pour_place", "pick_pour_return")


@pytest.fixture(scope="module")
def scenes() -> dict[str, Scene]:
    return {name: Scene(name) for name in TASKS}


def step(scene: Scene, seconds: float) -> None:
    for _ in range(int(round(seconds / scene.model.opt.timestep))):
        mujoco.mj_step(scene.model, scene.data)


def teleport_beans(scene: Scene, positions: np.ndarray) -> None:
    scene.task.cup.beans.set_positions(scene.data, positions)
    mujoco.mj_forward(scene.model, scene.data)


def on_table_ring(centre: tuple[float, float], radius: float, n: int, z: float = 0.006) -> np.ndarray:
    """``n`` bean centres on a circle of ``radius`` [m] around ``centre``, resting on the table."""
    angles = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack(
        [centre[0] + radius * np.cos(angles), centre[1] + radius * np.sin(angles), np.full(n, z)]
    )


def hold_cup_in_gripper(scene: Scene, seed: int = 0) -> None:
    """Reset, put the full cup between the open fingers of the robot at home, close them on it.

    Both arms' home poses point the tool straight down with the fingers closing along world y, so
    the pads pinch the cup's ±y walls; the cup then hangs in the air, well above every support.
    """
    scene.reset(seed)
    tcp = scene.data.site_xpos[scene.handles.ee_site_id].copy()
    scene.task.cup.fill(scene.data, tcp - np.array([0.0, 0.0, 0.03]), np.random.default_rng(seed))
    scene.data.ctrl[scene.gripper_actuator_id] = scene.robot.gripper_ctrl(1.0)
    mujoco.mj_forward(scene.model, scene.data)
    step(scene, 0.4)


def move_tool_to(scene: Scene, target: np.ndarray, rotation: np.ndarray) -> None:
    """Put the arm (kinematically) where its tool centre is at ``target`` with ``rotation``."""
    ik = DifferentialIK(scene.robot_name)
    q = scene.arm_q()
    for _ in range(400):
        position, current = ik.ee_pose(q)
        twist = np.concatenate([target - position, rotation_error(current, rotation)])
        q = np.clip(q + 0.5 * ik.solve(q, twist), ik.q_lower, ik.q_upper)
    assert np.linalg.norm(ik.ee_pose(q)[0] - target) < 0.003, "the test pose must be reachable"
    scene.data.qpos[scene.handles.arm_qpos_adr] = q
    mujoco.mj_forward(scene.model, scene.data)


DOWN = np.diag([1.0, -1.0, -1.0])  # tool z axis pointing down


# --------------------------------------------------------------------------------------------------
# Beans and resets.


@pytest.mark.parametrize("name", TASKS)
def test_cup_holds_at_least_twenty_beans(scenes, name):
    scene = scenes[name]
    assert scene.task.cup.count >= 20
    assert scene.task.object_names == ("cup",)
    scene.reset(0)
    assert scene.task.evaluate(scene.data).metrics["beans_total"] == scene.task.cup.count


@pytest.mark.parametrize("name", TASKS)
def test_beans_start_in_the_cup_at_rest_and_stay_there(scenes, name):
    scene = scenes[name]
    scene.reset(7)
    cup = scene.task.cup
    assert cup.beans_in_cup(scene.data).all()
    assert cup.beans.speeds(scene.data).max() < 0.01  # [m/s]: the reset let them settle
    assert scene.data.time == 0.0
    np.testing.assert_allclose(scene.arm_q(), scene.robot.q_home)
    step(scene, 1.0)
    assert cup.beans_in_cup(scene.data).all()
    assert cup.beans.speeds(scene.data).max() < 0.01
    assert cup.upright_cos(scene.data) > 0.999
    status = scene.task.evaluate(scene.data)
    assert status.involuntary_reset is None
    assert status.outcome == "failed" and not any(status.subtasks.values()) and not status.success


@pytest.mark.parametrize("name", TASKS)
def test_seeded_reset_is_deterministic(scenes, name):
    scene = scenes[name]

    def state_after(seed: int) -> np.ndarray:
        scene.reset(seed)
        step(scene, 0.2)
        return scene.data.qpos.copy()

    first, second, other = state_after(3), state_after(3), state_after(4)
    np.testing.assert_array_equal(first, second)
    assert not np.allclose(first, other)


@pytest.mark.parametrize("name", TASKS)
def test_a_cup_dropped_off_the_table_is_an_involuntary_reset(scenes, name):
    scene = scenes[name]
    scene.reset(1)
    assert scene.task.evaluate(scene.data).involuntary_reset is None
    set_free_pose(scene.model, scene.data, "cup", (1.05, 0.0, 0.05))  # past the table's far edge
    step(scene, 0.5)
    assert scene.task.evaluate(scene.data).involuntary_reset == "object_fell"
    scene.reset(1)
    assert scene.task.evaluate(scene.data).involuntary_reset is None


def test_spilt_beans_are_not_a_reset_but_the_arm_on_the_table_is(scenes):
    scene = scenes["pouring"]
    scene.reset(0)
    teleport_beans(scene, on_table_ring((0.30, 0.30), 0.05, scene.task.cup.count))
    status = scene.task.evaluate(scene.data)
    assert status.involuntary_reset is None
    assert status.metrics["beans_spilt"] == scene.task.cup.count
    move_tool_to(scene, np.array([0.30, -0.30, -0.06]), DOWN)  # palm pressed into the table
    assert scene.task.evaluate(scene.data).involuntary_reset == "collision_table"


def test_pressing_on_the_box_is_a_collision_but_fingertips_on_it_are_not(scenes):
    scene = scenes["pick_pour_place"]
    scene.reset(0)
    set_free_pose(scene.model, scene.data, "cup", (0.25, -0.1, 0.0))  # out of the way
    # Only the finger pads dip 2 mm into the box top (the pads reach 5 mm past the tool centre).
    move_tool_to(scene, np.array([*ppp.BOX_CENTRE, ppp.BOX_TOP + 0.003]), DOWN)
    box = frozenset({scene.model.geom("box").id})
    assert touching(scene.data, scene.handles.finger_geom_ids, box)
    assert scene.task.evaluate(scene.data).involuntary_reset is None
    move_tool_to(scene, np.array([*ppp.BOX_CENTRE, ppp.BOX_TOP - 0.06]), DOWN)  # hand inside the box
    assert scene.task.evaluate(scene.data).involuntary_reset == "collision_fixture"


# --------------------------------------------------------------------------------------------------
# Pouring: bean counting and success.


def test_beans_are_counted_in_the_bowl_on_the_table_and_in_the_cup(scenes):
    scene = scenes["pouring"]
    task = scene.task
    n = task.cup.count
    scene.reset(0)
    bowl = pouring.BOWL
    inside = on_table_ring(bowl.centre, bowl.inner_radius - 0.015, 12)
    outside = on_table_ring(bowl.centre, bowl.outer_radius + 0.03, n - 12)
    teleport_beans(scene, np.vstack([inside, outside]))
    metrics = task.evaluate(scene.data).metrics
    assert (metrics["beans_in_bowl"], metrics["beans_spilt"], metrics["beans_in_cup"]) == (12, n - 12, 0)

    # A bean falling from high above the bowl is not in it yet; one at the rim is.
    positions = task.cup.beans.positions(scene.data)
    positions[0] = [*bowl.centre, 0.2]  # was in the bowl
    positions[12] = [*bowl.centre, bowl.wall_height]  # was on the table
    teleport_beans(scene, positions)
    assert task.evaluate(scene.data).metrics["beans_in_bowl"] == 12 - 1 + 1

    # A full cup standing in the bowl: its beans are in the cup, not in the bowl.
    task.cup.fill(scene.data, (*bowl.centre, 0.0), np.random.default_rng(0))
    mujoco.mj_forward(scene.model, scene.data)
    metrics = task.evaluate(scene.data).metrics
    assert (metrics["beans_in_cup"], metrics["beans_in_bowl"]) == (n, 0)


def test_pouring_succeeds_only_with_the_cup_back_upright_and_half_the_beans_in_the_bowl(scenes):
    scene = scenes["pouring"]
    task = scene.task
    n = task.cup.count
    hold_cup_in_gripper(scene)
    status = task.evaluate(scene.data)
    assert status.subtasks == {"grasp": True, "pour": False, "place": False}
    assert status.outcome == "partial" and status.metrics["beans_in_cup"] == n

    def put_back(tilt: float, in_bowl: int):
        scene.data.ctrl[scene.gripper_actuator_id] = scene.robot.gripper_ctrl(0.0)
        quat = np.array([np.cos(tilt / 2), np.sin(tilt / 2), 0.0, 0.0])
        set_free_pose(scene.model, scene.data, "cup", (*pouring.CUP_SPOT, 0.0), quat)
        bowl = on_table_ring(pouring.BOWL.centre, 0.03, in_bowl)
        table = on_table_ring((0.25, 0.3), 0.04, n - in_bowl)
        teleport_beans(scene, np.vstack([bowl, table]))
        return task.evaluate(scene.data)

    needed = int(np.ceil(pouring.SUCCESS_FRACTION * n))
    status = put_back(0.0, needed - 1)
    assert status.subtasks == {"grasp": True, "pour": True, "place": True}
    assert not status.success and status.outcome == "partial"
    assert not put_back(np.radians(30.0), needed).success  # not upright
    status = put_back(0.0, needed)
    assert status.success and status.outcome == "complete"
    assert status.metrics["beans_in_bowl"] == needed


def test_a_cup_on_its_spot_is_not_placed_before_it_was_grasped(scenes):
    scene = scenes["pouring"]
    scene.reset(0)
    set_free_pose(scene.model, scene.data, "cup", (*pouring.CUP_SPOT, 0.0))
    teleport_beans(scene, on_table_ring(pouring.BOWL.centre, 0.03, scene.task.cup.count))
    status = scene.task.evaluate(scene.data)
    assert status.subtasks == {"grasp": False, "pour": True, "place": False}
    assert not status.success


# --------------------------------------------------------------------------------------------------
# Pick, pour and place: every outcome from a constructed state.


def _after_grasp_then(scene: Scene, *, beans: np.ndarray, cup_in_bin: bool):
    """Grasp for real, then let go and teleport the cup (upright) and the beans."""
    hold_cup_in_gripper(scene)
    grasp_status = scene.task.evaluate(scene.data)
    assert grasp_status.subtasks["grasp"]
    scene.data.ctrl[scene.gripper_actuator_id] = scene.robot.gripper_ctrl(0.0)
    cup_xy = ppp.BIN.centre if cup_in_bin else (0.25, -0.05)
    set_free_pose(scene.model, scene.data, "cup", (*cup_xy, 0.0))
    teleport_beans(scene, beans)
    return scene.task.evaluate(scene.data)


def _beans(scene: Scene, *, in_container: int, on_table: int) -> np.ndarray:
    """Beans in the container and on the table; the rest inside the cup standing in the bin."""
    n = scene.task.cup.count
    rest = n - in_container - on_table
    cup_beans = np.array([*ppp.BIN.centre, 0.03]) + 0.006 * np.column_stack(
        [np.cos(np.arange(rest)), np.sin(np.arange(rest)), np.arange(rest) % 3]
    )
    return np.vstack(
        [
            on_table_ring(ppp.CONTAINER.centre, 0.03, in_container),
            on_table_ring((0.25, 0.12), 0.04, on_table),
            cup_beans.reshape(-1, 3),
        ]
    )


def test_pick_pour_place_outcome_failed(scenes):
    scene = scenes["pick_pour_place"]
    scene.reset(0)
    status = scene.task.evaluate(scene.data)
    assert status.outcome == "failed" and not any(status.subtasks.values())


def test_pick_pour_place_outcome_complete(scenes):
    scene = scenes["pick_pour_place"]
    n = scene.task.cup.count
    needed = int(np.ceil(ppp.POUR_FRACTION * n))
    beans = _beans(scene, in_container=needed, on_table=n - needed)
    status = _after_grasp_then(scene, beans=beans, cup_in_bin=True)
    assert status.subtasks == {"grasp": True, "pour": True, "place": True}
    assert status.success and status.outcome == "complete"
    assert status.metrics["beans_in_container"] == needed


def test_pick_pour_place_outcome_just_missed_pour(scenes):
    scene = scenes["pick_pour_place"]
    n = scene.task.cup.count
    needed = int(np.ceil(ppp.POUR_FRACTION * n))
    # Every bean poured out, but most of them beside the container.
    beans = _beans(scene, in_container=needed - 1, on_table=n - needed + 1)
    status = _after_grasp_then(scene, beans=beans, cup_in_bin=True)
    assert status.subtasks == {"grasp": True, "pour": False, "place": True}
    assert not status.success and status.outcome == "just_missed_pour"
    assert status.metrics["beans_poured_out"] == n


def test_pick_pour_place_outcomes_follow_figure_4_9(scenes):
    """"Just Missed Pour": grasped the cup, then dropped it; "Partial": at most one subtask."""
    scene = scenes["pick_pour_place"]
    n = scene.task.cup.count
    needed = int(np.ceil(ppp.POUR_FRACTION * n))
    # Grasped, then thrown away full: the beans never left the cup (they are in the bin with it).
    status = _after_grasp_then(scene, beans=_beans(scene, in_container=0, on_table=0), cup_in_bin=True)
    assert status.outcome == "just_missed_pour" and status.metrics["beans_in_cup"] == n
    # Poured well beside the container, then the cup was let go on the table.
    status = _after_grasp_then(scene, beans=_beans(scene, in_container=0, on_table=n), cup_in_bin=False)
    assert status.subtasks == {"grasp": True, "pour": False, "place": False}
    assert status.outcome == "just_missed_pour"
    # Grasped and still held at the end: one subtask.
    hold_cup_in_gripper(scene)
    status = scene.task.evaluate(scene.data)
    assert status.subtasks == {"grasp": True, "pour": False, "place": False}
    assert status.outcome == "partial"
    # Poured into the container and dropped beside the bin.
    status = _after_grasp_then(scene, beans=_beans(scene, in_container=needed, on_table=0), cup_in_bin=False)
    assert status.subtasks == {"grasp": True, "pour": True, "place": False}
    assert status.outcome == "partial" and not status.success


def test_pick_pour_place_grasp_lift_is_measured_from_the_box_top(scenes):
    scene = scenes["pick_pour_place"]
    scene.reset(2)
    cup_pos, _ = scene.task.cup.cup_pose(scene.data)
    assert cup_pos[2] == pytest.approx(ppp.BOX_TOP, abs=0.002)  # it stands on the box
    assert not scene.task.cup.grasped()


# --------------------------------------------------------------------------------------------------
# The scripted expert completes both tasks (the demonstrations' source).


def test_rehearsal_rejects_a_plan_that_runs_into_the_table(scenes):
    scene = scenes["pouring"]
    table = frozenset({scene.model.geom("table").id})
    above = [Waypoint(np.array([0.40, 0.0, 0.30]), DOWN, tolerance_m=0.005)]
    through = [Waypoint(np.array([0.40, 0.0, -0.06]), DOWN, tolerance_m=0.005)]
    assert containers.rehearse(scene.handles, above, avoid_geoms=table)
    assert not containers.rehearse(scene.handles, through, avoid_geoms=table)
    # Out of reach: the waypoint times out.
    far = [Waypoint(np.array([1.5, 0.0, 0.3]), DOWN)]
    assert not containers.rehearse(scene.handles, far, avoid_geoms=table)


@pytest.mark.parametrize("name", TASKS)
def test_expert_completes_the_task(scenes, name):
    from server.control.expert import run_expert_episode

    result = run_expert_episode(name, seed=5, scene=scenes[name])
    assert result.success, result.end_reason
    assert result.loop.status.outcome == "complete"
    assert [e.detail for e in result.loop.events if e.kind == "subtask"] == ["grasp", "pour", "place"]


@pytest.mark.parametrize("robot", ["panda", "gen3_lite"])
@pytest.mark.parametrize("name", TASKS)
def test_a_pinched_cup_takes_the_cups_stiff_contact_and_keeps_its_beans(name, robot):
    """The finger pads pinch the cup through explicit contact pairs with the cup's 4 ms time
    constant: held for two seconds, the pads sink about 0.1 mm into the 3 mm walls (7 mm, through
    the wall, with the two geoms' parameters averaged), the cup hangs still and no bean leaves it."""
    scene = Scene(name, robot)
    hold_cup_in_gripper(scene)
    m, d = scene.model, scene.data
    pads = {m.geom(n).id for n in scene.robot.finger_geoms}
    cup = m.body("cup").id
    height = d.xpos[cup][2]
    penetration, solrefs = [], set()
    for _ in range(200):
        step(scene, 0.01)
        for contact in d.contact[: d.ncon]:
            g1, g2 = contact.geom
            if {m.geom_bodyid[g1], m.geom_bodyid[g2]} & {cup} and {g1, g2} & pads:
                penetration.append(-contact.dist)
                solrefs.add(tuple(np.round(contact.solref, 4)))
    assert penetration, "the pads must touch the cup"
    assert solrefs == {(0.004, 1.0)}
    assert max(penetration) < 0.5e-3
    assert scene.task.cup.grasped()
    assert abs(d.xpos[cup][2] - height) < 0.5e-3
    assert scene.task.cup.beans_in_cup(d).sum() == scene.task.cup.count


def test_pick_pour_return_puts_the_cup_back_on_the_platform(scenes):
    """§4.2's Pour: the scene has no bin, the cup standing on the box at the start is not placed,
    and it counts as placed once grasped, then upright on the box top again and let go."""
    scene = scenes["pick_pour_return"]
    scene.reset(0)
    assert "bin" not in [scene.model.body(i).name for i in range(scene.model.nbody)]
    status = scene.task.evaluate(scene.data)
    assert not any(status.subtasks.values()) and status.outcome == "failed"
    hold_cup_in_gripper(scene)
    assert scene.task.evaluate(scene.data).subtasks["grasp"]
    scene.data.ctrl[scene.gripper_actuator_id] = scene.robot.gripper_ctrl(0.0)
    scene.task.cup.fill(scene.data, (*ppp.BOX_CENTRE, ppp.BOX_TOP), np.random.default_rng(0))  # full, on the box
    step(scene, 0.3)
    status = scene.task.evaluate(scene.data)
    assert status.subtasks == {"grasp": True, "pour": False, "place": True}
    assert not status.success and status.outcome == "just_missed_pour"
    # On its side on the box top is not placed.
    scene.reset(1)
    hold_cup_in_gripper(scene)
    scene.task.evaluate(scene.data)
    scene.data.ctrl[scene.gripper_actuator_id] = scene.robot.gripper_ctrl(0.0)
    set_free_pose(scene.model, scene.data, "cup", (*ppp.BOX_CENTRE, ppp.BOX_TOP + 0.03), quat=(0.7071068, 0.7071068, 0.0, 0.0))
    assert not scene.task.cup_placed(scene.data)
