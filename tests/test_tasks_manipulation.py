"""Predicates, outcomes, involuntary-reset detectors and seeded resets of the manipulation tasks:
table_cleaning, pick_place, practice_blocks, barrier and shelf.

Solved and failed states are built by hand: objects are placed with ``set_free_pose`` and the arm is
put where a test needs it by iterating the differential IK on the arm-only kinematics model.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from server.sim.builders import set_free_pose, top_down_rotation, yaw_quat
from server.sim.ik import DifferentialIK
from server.sim.robots import robot_names
from server.sim.scene import Scene
from server.sim.servo import rotation_error
from server.sim.tasks import barrier, pick_place, practice_blocks, shelf, table_cleaning
from server.sim.tasks.base import TaskStatus

TASKS = ("table_cleaning", "pick_place", "practice_blocks", "barrier", "shelf")
_SCENES: dict[tuple[str, str], Scene] = {}


def scene_for(task: str, robot: str | None = None, *, seed: int = 0) -> Scene:
    """A cached scene, freshly reset with ``seed``."""
    key = (task, robot)
    if key not in _SCENES:
        _SCENES[key] = Scene(task, robot)
    scene = _SCENES[key]
    scene.reset(seed)
    return scene


def settle(scene: Scene, seconds: float = 0.3) -> TaskStatus:
    """Step the physics (arm servos holding their targets) and evaluate the task."""
    for _ in range(int(seconds / scene.model.opt.timestep)):
        mujoco.mj_step(scene.model, scene.data)
    return scene.task.evaluate(scene.data)


def place(scene: Scene, body: str, xyz, yaw: float = 0.0) -> None:
    set_free_pose(scene.model, scene.data, body, xyz, yaw_quat(yaw))
    mujoco.mj_forward(scene.model, scene.data)


def put_tool(scene: Scene, target, *, yaw: float = 0.0) -> None:
    """Set the arm (and its servo targets) so the tool centre point is at ``target``, pointing down."""
    ik = DifferentialIK(scene.robot_name, damping=0.02)
    rotation = top_down_rotation(yaw)
    q = scene.arm_q()
    target = np.asarray(target, dtype=float)
    for _ in range(400):
        position, current = ik.ee_pose(q)
        error = np.concatenate([target - position, rotation_error(current, rotation)])
        if np.linalg.norm(error) < 1e-5:
            break
        q = np.clip(q + ik.solve(q, error), scene.robot.q_lower, scene.robot.q_upper)
    np.testing.assert_allclose(ik.ee_pose(q)[0], target, atol=2e-3)
    scene.data.qpos[scene.handles.arm_qpos_adr] = q
    scene.data.qvel[:] = 0.0
    scene.data.ctrl[scene.arm_actuator_ids] = q
    mujoco.mj_forward(scene.model, scene.data)


def grasp(scene: Scene, tool_target) -> TaskStatus:
    """Put the open gripper at ``tool_target``, close it, let it squeeze, and evaluate."""
    put_tool(scene, tool_target)
    scene.data.ctrl[scene.gripper_actuator_id] = scene.robot.gripper_ctrl(1.0)
    return settle(scene, 0.6)


# --------------------------------------------------------------------------------------------------
# After a reset: unsolved, nothing to reset, the same start for the same seed.


@pytest.mark.parametrize("robot", robot_names())
@pytest.mark.parametrize("task", TASKS)
def test_reset_state_is_unsolved_and_stable(task, robot):
    scene = scene_for(task, robot, seed=5)
    status = settle(scene, 0.5)
    assert not status.success
    assert status.outcome == "failed"
    assert not any(status.subtasks.values())
    assert status.involuntary_reset is None, "objects must rest, and the arm at home touch nothing"


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_object_poses_and_perturbations_are_small(task):
    scene = scene_for(task)
    ids = [scene.model.body(name).id for name in scene.task.object_names]

    def poses(seed: int) -> np.ndarray:
        scene.reset(seed)
        return np.hstack([scene.data.xpos[ids], scene.data.xquat[ids]])  # (objects, 7)

    first = poses(7)
    np.testing.assert_array_equal(poses(7), first)
    other = poses(8)
    assert not np.allclose(other[:, :2], first[:, :2]), "another seed must move the objects"
    # Perturbations stay within the documented ±1.5 cm per axis of the nominal start.
    assert np.abs(other[:, :2] - first[:, :2]).max() <= 2 * 0.015 + 1e-9


def test_expert_plans_use_a_top_down_gripper():
    scene = scene_for("barrier")
    plan = scene.task.expert_plan(scene.data, np.random.default_rng(0))
    for waypoint in plan:
        np.testing.assert_allclose(waypoint.rotation[:, 2], [0, 0, -1], atol=1e-9)
    assert {w.gripper for w in plan} == {0.0, 1.0}


# --------------------------------------------------------------------------------------------------
# Table cleaning.


def test_table_cleaning_success_partial_and_latching():
    scene = scene_for("table_cleaning")
    items = table_cleaning.ITEMS
    for k, (name, shape, (x, _), direction, _) in enumerate(items):
        if k < 2:
            z = table_cleaning.CUBE_HALF if shape == "cube" else table_cleaning.PUCK_HALF_HEIGHT
            place(scene, name, (x, direction * 0.22, z))
    status = settle(scene)
    assert not status.success and status.outcome == "partial"
    assert status.metrics["objects_cleared"] == 2
    assert [status.subtasks[f"cleared_{k}"] for k in range(1, 6)] == [True, True, False, False, False]

    # Pushed back inside: the count drops, the reached subtasks stay reached until the reset.
    name, shape, xy, _, _ = items[0]
    place(scene, name, (*xy, table_cleaning.CUBE_HALF))
    status = settle(scene)
    assert status.metrics["objects_cleared"] == 1
    assert status.subtasks["cleared_2"] and status.outcome == "partial"

    for name, shape, (x, _), direction, _ in items:
        z = table_cleaning.CUBE_HALF if shape == "cube" else table_cleaning.PUCK_HALF_HEIGHT
        place(scene, name, (x, direction * 0.22, z))
    status = settle(scene)
    assert status.success and status.outcome == "complete"
    assert all(status.subtasks.values()) and status.involuntary_reset is None

    scene.reset(0)
    assert scene.task.evaluate(scene.data).outcome == "failed"


def test_table_cleaning_an_item_on_the_line_is_not_cleared():
    scene = scene_for("table_cleaning")
    name = table_cleaning.ITEMS[0][0]
    x, edge, z = table_cleaning.BOUNDARY_CENTER[0], table_cleaning.BOUNDARY_HALF[1], table_cleaning.CUBE_HALF
    # Centre 1 cm past the edge: a third of the 3 cm cube is still over the line.
    place(scene, name, (x, edge + 0.01, z))
    assert settle(scene).metrics["objects_cleared"] == 0
    place(scene, name, (x, edge + 0.02, z))
    assert settle(scene).metrics["objects_cleared"] == 1


# --------------------------------------------------------------------------------------------------
# Pick and place.


def test_pick_place_success_needs_upright_on_goal_and_released():
    scene = scene_for("pick_place")
    half = pick_place.BOTTLE_HALF_HEIGHT
    gx, gy = pick_place.GOAL_XY
    place(scene, "bottle", (gx + 0.01, gy - 0.01, half))
    status = settle(scene)
    assert status.success and status.outcome == "complete" and status.subtasks["place"]
    assert status.metrics["goal_distance_m"] == pytest.approx(np.hypot(0.01, 0.01), abs=2e-3)

    # Lying on its side on the goal spot does not count.
    scene.reset(0)
    lying = (np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0)  # axis along world y
    set_free_pose(scene.model, scene.data, "bottle", (gx, gy, pick_place.BOTTLE_RADIUS), lying)
    assert not settle(scene).success
    # Standing 5 cm off the goal does not count either.
    scene.reset(0)
    place(scene, "bottle", (gx, gy + 0.05, half))
    assert not settle(scene).success


def test_pick_place_grasp_is_partial_and_latches():
    scene = scene_for("pick_place")
    x, y, _ = scene.data.xpos[scene.model.body("bottle").id]
    status = grasp(scene, (x, y, 2 * pick_place.BOTTLE_HALF_HEIGHT - 0.04))
    assert status.subtasks["grasp"] and not status.subtasks["lift"]
    assert status.outcome == "partial" and status.involuntary_reset is None
    # Let go: the grasp stays reached for this episode.
    scene.data.ctrl[scene.gripper_actuator_id] = scene.robot.gripper_ctrl(0.0)
    status = settle(scene, 0.5)
    assert status.subtasks["grasp"] and status.outcome == "partial"


# --------------------------------------------------------------------------------------------------
# Practice blocks.


def test_practice_blocks_success_and_partial():
    scene = scene_for("practice_blocks")
    blocks = practice_blocks.BLOCKS
    place(scene, blocks[0][0], (*blocks[0][2], practice_blocks.BLOCK_HALF))
    status = settle(scene)
    assert status.metrics["blocks_placed"] == 1 and status.outcome == "partial"
    assert status.subtasks["placed_1"] and not status.subtasks["placed_2"]
    for name, _, spot, _ in blocks:
        place(scene, name, (*spot, practice_blocks.BLOCK_HALF), yaw=0.3)
    status = settle(scene)
    assert status.success and status.outcome == "complete"


def test_practice_blocks_a_block_held_over_the_area_is_not_placed():
    scene = scene_for("practice_blocks")
    name, _, spot, _ = practice_blocks.BLOCKS[1]
    place(scene, name, (*spot, practice_blocks.BLOCK_HALF))
    status = grasp(scene, (*spot, practice_blocks.BLOCK_HALF))
    assert status.subtasks["grasp"] and status.metrics["blocks_placed"] == 0


# --------------------------------------------------------------------------------------------------
# Barrier.


def test_barrier_success_and_partial():
    scene = scene_for("barrier")
    top = barrier.PLATFORM_HEIGHT + barrier.CUBE_HALF
    place(scene, "cube", (*barrier.PLATFORM_CENTER, top))
    status = settle(scene)
    assert status.success and status.outcome == "complete" and status.involuntary_reset is None

    # On the table beside the platform: past the barrier, but not placed.
    scene.reset(0)
    place(scene, "cube", (barrier.PLATFORM_CENTER[0], 0.30, barrier.CUBE_HALF))
    status = settle(scene)
    assert not status.success and status.outcome == "failed"

    scene.reset(0)
    x, y, z = scene.data.xpos[scene.model.body("cube").id]
    status = grasp(scene, (x, y, z))
    assert status.subtasks["grasp"] and not status.subtasks["over_barrier"]
    assert status.outcome == "partial"


@pytest.mark.parametrize("robot", robot_names())
def test_barrier_collisions_reset(robot):
    scene = scene_for("barrier", robot)
    # The fingers inside the wall (turned to lie along it: open, they could straddle it untouched).
    put_tool(scene, (0.40, 0.0, 0.08), yaw=np.pi / 2)
    assert scene.task.evaluate(scene.data).involuntary_reset == "collision_barrier"
    # The cube (not the arm) pushed against the wall also counts.
    scene.reset(0)
    against_wall = -barrier.BARRIER_HALF_THICKNESS - barrier.CUBE_HALF + 0.002  # 2 mm into it
    place(scene, "cube", (0.40, against_wall, barrier.CUBE_HALF))
    assert scene.task.evaluate(scene.data).involuntary_reset == "collision_barrier"


# --------------------------------------------------------------------------------------------------
# Shelf.


def test_shelf_success_and_partial():
    scene = scene_for("shelf")
    place(scene, "cube", (*shelf.BOX_CENTER, shelf.CUBE_HALF), yaw=0.4)
    status = settle(scene)
    assert status.success and status.outcome == "complete" and status.involuntary_reset is None

    # Fallen to the table beside the box: not a success, not a reset either.
    scene.reset(0)
    place(scene, "cube", (0.30, -0.02, shelf.CUBE_HALF))
    status = settle(scene)
    assert not status.success and status.outcome == "failed" and status.involuntary_reset is None

    scene.reset(0)
    x, y, z = scene.data.xpos[scene.model.body("cube").id]
    status = grasp(scene, (x, y, z))
    assert status.subtasks["grasp"] and not status.subtasks["off_shelf"]
    assert status.outcome == "partial" and status.involuntary_reset is None


@pytest.mark.parametrize("robot", robot_names())
def test_shelf_collisions_reset(robot):
    scene = scene_for("shelf", robot)
    sx, sy = shelf.SHELF_CENTER
    # The hand pushed down into the board.
    put_tool(scene, (sx - 0.04, sy - 0.04, shelf.SHELF_TOP - 0.065))
    assert scene.task.evaluate(scene.data).involuntary_reset == "collision_shelf"
    # The fingers into a post.
    scene.reset(0)
    post = scene.model.geom("shelf_post_right")
    put_tool(scene, (post.pos[0], post.pos[1], 0.12))
    assert scene.task.evaluate(scene.data).involuntary_reset == "collision_shelf"
    # Finger tips brushing the board's top while grasping are normal.
    scene.reset(0)
    put_tool(scene, (sx - 0.05, sy - 0.05, shelf.SHELF_TOP + 0.002))
    assert scene.task.evaluate(scene.data).involuntary_reset is None


# --------------------------------------------------------------------------------------------------
# Shared detectors: a dropped object and the arm hitting the table.


@pytest.mark.parametrize("task", TASKS)
def test_an_object_off_the_table_is_an_involuntary_reset(task):
    scene = scene_for(task)
    place(scene, scene.task.object_names[0], (1.2, 0.0, -0.3))
    assert scene.task.evaluate(scene.data).involuntary_reset == "object_fell"


@pytest.mark.parametrize("robot", robot_names())
@pytest.mark.parametrize("task", ["table_cleaning", "barrier"])
def test_the_hand_in_the_table_resets_but_finger_pads_brushing_it_do_not(task, robot):
    scene = scene_for(task, robot)
    put_tool(scene, (0.30, -0.28, 0.001))  # pad tips about 4 mm into the table top
    assert scene.task.evaluate(scene.data).involuntary_reset is None
    put_tool(scene, (0.30, -0.28, -0.07))  # the hand itself below the table top
    assert scene.task.evaluate(scene.data).involuntary_reset == "collision_table"
