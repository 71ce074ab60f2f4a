"""Contract tests over every registered task on every registered robot (dm_control suite style)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from server.cli import main
from server.control.loop import Command, ControlLoop
from server.sim.robots import robot_names
from server.sim.scene import Scene
from server.sim.tasks import get_task, task_names
from server.sim.tasks.base import TaskStatus, Waypoint

PAIRS = [(task, robot) for task in task_names() for robot in robot_names()]


@pytest.fixture(scope="module")
def scenes() -> dict[tuple[str, str], Scene]:
    return {}


def scene_for(scenes, task: str, robot: str) -> Scene:
    if (task, robot) not in scenes:
        scenes[(task, robot)] = Scene(task, robot)
    return scenes[(task, robot)]


def test_the_thesis_tasks_are_registered():
    assert set(task_names()) >= {
        "table_cleaning",
        "pick_place",
        "pouring",
        "pick_pour_place",
        "barrier",
        "shelf",
        "practice_blocks",
    }
    assert set(robot_names()) >= {"panda", "gen3_lite"}


def test_thesis_pairings_are_the_defaults():
    assert get_task("barrier").default_robot == "gen3_lite"
    assert get_task("shelf").default_robot == "gen3_lite"
    assert get_task("pouring").default_robot == "panda"
    assert get_task("pick_pour_place").default_robot == "panda"
    assert get_task("pick_pour_place").outcomes == ("complete", "just_missed_pour", "partial", "failed")


@pytest.mark.parametrize("task", task_names())
def test_task_spec_conforms(task):
    cls = get_task(task)
    assert cls.name == task
    assert cls.description, "every task describes itself for the participant and the experimenter"
    assert cls.time_limit_s > 0
    assert cls.default_robot in robot_names()
    assert cls.subtask_names and len(set(cls.subtask_names)) == len(cls.subtask_names)
    assert "failed" in cls.outcomes and "complete" in cls.outcomes
    assert len(set(cls.outcomes)) == len(cls.outcomes)
    assert len(set(cls.object_names)) == len(cls.object_names)


@pytest.mark.parametrize("task", task_names())
def test_protocols_see_the_task_with_its_time_limit(task):
    from server.protocols import registered_names

    assert registered_names().tasks[task].time_limit_s == float(get_task(task).time_limit_s)


@pytest.mark.parametrize(("task", "robot"), PAIRS)
def test_reset_is_seeded_and_unsolved(scenes, task, robot):
    scene = scene_for(scenes, task, robot)
    scene.reset(seed=3)
    first = scene.data.qpos.copy()
    scene.reset(seed=3)
    np.testing.assert_array_equal(scene.data.qpos, first)
    scene.reset(seed=4)
    assert not np.array_equal(scene.data.qpos, first), "a different seed must change the start state"
    scene.reset(seed=3)
    status = scene.task.evaluate(scene.data)
    assert isinstance(status, TaskStatus)
    assert not status.success
    assert status.involuntary_reset is None
    assert set(status.subtasks) == set(scene.task.subtask_names)
    assert status.outcome in scene.task.outcomes
    np.testing.assert_allclose(scene.arm_q(), scene.robot.q_home)


@pytest.mark.parametrize(("task", "robot"), PAIRS)
def test_identical_seeds_and_inputs_give_identical_trajectories(scenes, task, robot):
    def trajectory() -> np.ndarray:
        scene = Scene(task, robot)
        from models import make_action_map

        loop = ControlLoop(scene, make_action_map("joint_ms", robot), seed=11)
        loop.start_trial()
        for i in range(60):
            loop.tick(Command(axes=(np.sin(i / 9), np.cos(i / 7) * 0.5), gripper=0.3, mode=i == 30))
        ticks = loop.log.array()
        assert np.isfinite(ticks).all(), "tick records must be finite"
        return ticks

    np.testing.assert_array_equal(trajectory(), trajectory())


@pytest.mark.parametrize(("task", "robot"), PAIRS)
def test_expert_plan_is_well_formed(scenes, task, robot):
    scene = scene_for(scenes, task, robot)
    scene.reset(seed=0)
    plan = scene.task.expert_plan(scene.data, np.random.default_rng(0))
    assert plan and all(isinstance(w, Waypoint) for w in plan)
    for w in plan:
        assert np.shape(w.position) == (3,) and np.isfinite(w.position).all()
        assert 0.0 <= w.gripper <= 1.0
        if w.rotation is not None:
            rotation = np.asarray(w.rotation)
            np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)


def test_tasks_json_lists_tasks_and_robots(capsys):
    assert main(["tasks", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    names = [t["name"] for t in payload["tasks"]]
    assert names == task_names() and all(isinstance(n, str) for n in names)
    assert [r["name"] for r in payload["robots"]] == robot_names()
    barrier = next(t for t in payload["tasks"] if t["name"] == "barrier")
    assert barrier["default_robot"] == "gen3_lite"


def test_unknown_task_and_robot_name_the_known_ones():
    with pytest.raises(KeyError, match=r"unknown task 'nope'; known tasks: .*pick_place"):
        Scene("nope")
    with pytest.raises(KeyError, match=r"unknown robot 'ur5'; known robots: gen3_lite, panda"):
        Scene("pick_place", "ur5")
