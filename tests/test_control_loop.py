"""The fixed-rate control loop: input validation, tick order, limits, events and trial control."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models import make_action_map
from server.cli import main
from server.control.loop import Command, ControlLoop, LoopConfig
from server.kernel.errors import ConfigError, InvalidInputError
from server.sim.demos import load_demos
from server.sim.scene import Scene
from server.sim.tasks.base import TaskStatus

TASK = "pick_place"


@pytest.fixture
def loop() -> ControlLoop:
    scene = Scene(TASK, "panda")
    return ControlLoop(scene, make_action_map("joint_ms", "panda", {"joint_speed": 0.5}), seed=0)


# ---- input validation at the boundary -----------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"axes": (float("nan"), 0.0)}, r"axes\[0\] must be finite, got nan"),
        ({"axes": (0.0, float("inf"))}, r"axes\[1\] must be finite, got inf"),
        ({"axes": (1.5, 0.0)}, r"axes\[0\] must be in \[-1, 1\], got 1.5"),
        ({"axes": (0.0,)}, r"axes must be a pair of numbers"),
        ({"axes": ("a", 0.0)}, r"axes and gripper must be numbers"),
        ({"gripper": 2.0}, r"gripper must be a finite number in \[0, 1\], got 2.0"),
        ({"gripper": float("nan")}, r"gripper must be a finite number in \[0, 1\], got nan"),
        ({"mode": 1}, r"mode must be a boolean, got 1"),
    ],
)
def test_bad_input_is_rejected_with_a_clear_error(kwargs, message):
    with pytest.raises(InvalidInputError, match=message):
        Command(**kwargs)


@given(st.floats(-1, 1), st.floats(-1, 1))
def test_axes_are_clipped_to_the_unit_disc(a0, a1):
    clipped = Command(axes=(a0, a1)).clipped_axes()
    assert np.linalg.norm(clipped) <= 1.0 + 1e-12
    if np.hypot(a0, a1) <= 1.0:
        np.testing.assert_array_equal(clipped, [a0, a1])
    else:
        np.testing.assert_allclose(clipped / np.linalg.norm(clipped), np.array([a0, a1]) / np.hypot(a0, a1))


def test_bad_config_is_rejected():
    with pytest.raises(ConfigError, match=r"rate_hz must be in \[1, 2000\], got 0"):
        LoopConfig(rate_hz=0)
    with pytest.raises(ConfigError, match="substeps must be an integer"):
        LoopConfig(substeps=0)


def test_map_for_another_robot_is_refused():
    with pytest.raises(ConfigError, match="has state_dim 6 but robot 'panda' has 7 joints"):
        ControlLoop(Scene(TASK, "panda"), make_action_map("joint_ms", "gen3_lite"))


# ---- the tick ------------------------------------------------------------------------------------


def test_the_arm_holds_still_until_the_trial_starts(loop):
    q0 = loop.q_target.copy()
    for _ in range(20):
        loop.tick(Command(axes=(1.0, 1.0)))
    np.testing.assert_array_equal(loop.q_target, q0)
    assert len(loop.log) == 0


def test_euler_integration_of_the_map(loop):
    loop.start_trial()
    q0 = loop.q_target.copy()
    for _ in range(10):
        loop.tick(Command(axes=(0.6, -0.4)))
    expected = q0.copy()
    expected[0] += 10 * 0.01 * 0.5 * 0.6
    expected[1] += 10 * 0.01 * 0.5 * -0.4
    np.testing.assert_allclose(loop.q_target, expected, atol=1e-12)
    # The position servos track the integrated target.
    np.testing.assert_allclose(loop.scene.arm_q(), loop.q_target, atol=0.02)


def test_velocity_is_clipped_to_the_robot_limits(loop):
    loop.start_trial()
    q0 = loop.q_target.copy()
    loop.tick(joint_velocity=np.full(7, 100.0))
    np.testing.assert_allclose((loop.q_target - q0) / 0.01, loop.scene.robot.velocity_limit)
    ticks = loop.ticks()
    np.testing.assert_allclose(ticks["qdot_cmd_0"], [2.175])


def test_joints_stop_short_of_their_position_limits(loop):
    loop.start_trial()
    upper = loop.scene.robot.q_upper[0]
    for _ in range(400):
        loop.tick(joint_velocity=np.array([2.0, 0, 0, 0, 0, 0, 0]))
    assert loop.q_target[0] == pytest.approx(upper - loop.config.limit_margin)
    assert loop.scene.arm_q()[0] < upper


def test_nan_from_a_map_never_moves_the_arm(loop):
    class Broken:
        name, state_dim, n_modes = "broken", 7, 1

        def velocity(self, state, action, mode):
            return np.full(7, np.nan)

        def reset(self):
            pass

    loop.action_map = Broken()
    loop.start_trial()
    q0 = loop.q_target.copy()
    loop.tick(Command(axes=(1.0, 0.0)))
    np.testing.assert_array_equal(loop.q_target, q0)


def test_script_velocity_must_be_finite(loop):
    loop.start_trial()
    with pytest.raises(InvalidInputError, match="joint_velocity must be 7 finite numbers"):
        loop.tick(joint_velocity=np.array([np.inf, 0, 0, 0, 0, 0, 0]))


def test_tick_records_have_the_documented_columns(loop):
    loop.start_trial()
    for i in range(5):
        loop.tick(Command(axes=(0.2, 0.1), gripper=1.0))
    ticks = loop.ticks()
    columns = loop.log.columns()
    assert columns[:8] == ["t", "axis_0", "axis_1", "gripper_cmd", "button_mode", "button_reset", "button_start", "mode"]
    assert {"q_6", "qdot_6", "qdot_cmd_6", "ee_x", "ee_qw", "gripper_pos"} <= set(columns)
    assert any(c.startswith("obj_") for c in columns)
    np.testing.assert_allclose(ticks["t"], [0.01, 0.02, 0.03, 0.04, 0.05])
    np.testing.assert_allclose(ticks["axis_0"], 0.2)
    np.testing.assert_allclose(ticks["gripper_cmd"], 1.0)
    # The recorded end-effector pose is the forward kinematics of the recorded q.
    from server.sim.kinematics import RobotKinematics

    q_last = np.array([ticks[f"q_{i}"][-1] for i in range(7)])
    position, _ = RobotKinematics("panda").ee_pose(q_last)
    np.testing.assert_allclose([ticks["ee_x"][-1], ticks["ee_y"][-1], ticks["ee_z"][-1]], position, atol=1e-9)
    quat = np.array([ticks[c][-1] for c in ("ee_qw", "ee_qx", "ee_qy", "ee_qz")])
    assert np.linalg.norm(quat) == pytest.approx(1.0)


def test_every_expanded_row_is_the_forward_kinematics_of_its_own_state(loop):
    """The expansion reuses one scratch state for every row and builds the columns at the end:
    each row must still carry its own row's poses (checked against a fresh state per row), and a
    second expansion of the same rows gives the same table."""
    import mujoco

    loop.start_trial()
    for i in range(30):
        loop.tick(Command(axes=(0.8 * np.sin(i / 4), 0.6), gripper=float(i % 2)))
    log = loop.log
    raw = log.raw()
    first, again = log.columns_of(raw), log.columns_of(raw)
    model, handles = loop.scene.model, loop.scene.handles
    names = list(loop.scene.task.object_names)
    ids = loop.scene.object_body_ids
    assert names and len(raw) == 30
    for i, row in enumerate(raw):
        data = mujoco.MjData(model)
        data.qpos[:] = row[log.qpos_cols]
        mujoco.mj_kinematics(model, data)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[handles.ee_site_id])
        expected = {"ee_x": data.site_xpos[handles.ee_site_id][0], "ee_z": data.site_xpos[handles.ee_site_id][2],
                    "ee_qw": quat[0], "ee_qz": quat[3]}
        for name, body in zip(names, ids):
            for axis, value in zip(("x", "y", "z", "qw", "qx", "qy", "qz"), (*data.xpos[body], *data.xquat[body])):
                expected[f"obj_{name}_{axis}"] = value
        for column, value in expected.items():
            assert first[column][i] == value, (i, column)
    for column in first:
        np.testing.assert_array_equal(first[column], again[column])


# ---- buttons and events -------------------------------------------------------------------------


def test_mode_button_switches_once_per_press(loop):
    loop.start_trial()
    for _ in range(5):
        loop.tick(Command(mode=True))
    assert loop.mode == 1
    loop.tick(Command())
    loop.tick(Command(mode=True))
    assert loop.mode == 2
    switches = [e for e in loop.events if e.kind == "mode_switch"]
    assert [e.detail for e in switches] == ["1", "2"]
    assert loop.ticks()["mode"][-1] == 2


def test_the_mode_button_does_nothing_before_the_trial_starts(loop):
    loop.tick(Command(mode=True))
    loop.tick(Command())
    assert loop.mode == 0 and loop.status.mode == 0
    loop.start_trial()
    loop.tick(Command(mode=True))
    assert loop.mode == 1


def test_modes_wrap_around(loop):
    loop.start_trial()
    for _ in range(loop.n_modes):
        loop.tick(Command(mode=True))
        loop.tick(Command())
    assert loop.mode == 0


def test_voluntary_reset_restores_home_and_is_an_event(loop):
    loop.start_trial()
    for _ in range(30):
        loop.tick(Command(axes=(1.0, 1.0)))
    assert not np.allclose(loop.q_target, loop.scene.robot.q_home)
    for _ in range(3):  # held: one reset
        loop.tick(Command(reset=True))
    resets = [e for e in loop.events if e.kind == "reset_voluntary"]
    assert len(resets) == 1 and resets[0].t == pytest.approx(0.30)
    assert loop.status.trial_active, "a reset does not end the trial"
    assert loop.status.trial_time_s == pytest.approx(0.33), "nor restart its clock"
    np.testing.assert_allclose(loop.q_target, loop.scene.robot.q_home, atol=1e-12)


def test_involuntary_reset_from_the_task_detector(loop, monkeypatch):
    loop.start_trial()
    evaluate = loop.scene.task.evaluate

    def fell(data):
        status = evaluate(data)
        return TaskStatus(status.subtasks, False, "failed", involuntary_reset="object_fell")

    monkeypatch.setattr(loop.scene.task, "evaluate", fell)
    for _ in range(loop.config.evaluate_every):
        loop.tick()
    events = [(e.kind, e.detail) for e in loop.events]
    assert ("reset_involuntary", "object_fell") in events
    assert loop.status.trial_active


def test_success_ends_the_trial_and_subtasks_are_latched(loop, monkeypatch):
    loop.start_trial()
    names = loop.scene.task.subtask_names
    calls = {"n": 0}

    def progress(data):
        calls["n"] += 1
        done = calls["n"] == 1  # first subtask true once, then false again
        subtasks = {name: (done and i == 0) for i, name in enumerate(names)}
        return TaskStatus(subtasks, calls["n"] >= 3, "complete" if calls["n"] >= 3 else "partial")

    monkeypatch.setattr(loop.scene.task, "evaluate", progress)
    for _ in range(3 * loop.config.evaluate_every + 5):
        loop.tick()
    assert loop.status.subtasks[names[0]] is True
    assert not loop.status.trial_active and loop.status.end_reason == "success"
    kinds = [e.kind for e in loop.events]
    assert kinds.count("subtask") == 1 and kinds[-1] == "trial_end"
    assert loop.status.trial_time_s == pytest.approx(0.15)


def test_time_limit_is_enforced_on_simulated_time():
    scene = Scene(TASK, "panda")
    loop = ControlLoop(scene, make_action_map("joint_ms", "panda"), config=LoopConfig(time_limit_s=0.5))
    loop.start_trial()
    for _ in range(80):
        loop.tick()
    assert loop.status.end_reason == "timeout"
    assert loop.status.trial_time_s == pytest.approx(0.5)
    assert len(loop.log) == 50


def test_the_loop_ignores_the_start_button(loop):
    # Trials start and end through start_trial/end_trial: the start button is the input pump's.
    loop.tick(Command(start=True))
    assert not loop.status.trial_active and loop.events == []
    loop.start_trial()
    loop.tick(Command())
    loop.tick(Command(start=True))
    assert loop.status.trial_active
    loop.end_trial("participant")
    assert [e.kind for e in loop.events] == ["trial_start", "trial_end"]


def test_rate_is_configurable():
    scene = Scene(TASK, "panda")
    loop = ControlLoop(scene, make_action_map("joint_ms", "panda"), config=LoopConfig(rate_hz=50, substeps=4))
    assert scene.model.opt.timestep == pytest.approx(0.005)
    loop.start_trial()
    loop.tick()
    assert loop.status.trial_time_s == pytest.approx(0.02)


@settings(max_examples=10, deadline=None)
@given(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), min_size=5, max_size=30))
def test_commanded_joints_never_leave_their_limits(axes_sequence):
    scene = Scene(TASK, "panda")
    loop = ControlLoop(scene, make_action_map("joint_ms", "panda", {"joint_speed": 2.5}))
    loop.start_trial()
    robot = scene.robot
    for i, axes in enumerate(axes_sequence):
        loop.tick(Command(axes=axes, mode=i % 3 == 0))
        assert (loop.q_target >= robot.q_lower).all() and (loop.q_target <= robot.q_upper).all()
        assert (np.abs(loop.log.raw()[-1, loop.log.cmd_cols]) <= robot.velocity_limit + 1e-9).all()


# ---- commands built on the loop -----------------------------------------------------------------


def test_demos_command_writes_the_documented_format(tmp_path, capsys):
    out = tmp_path / "demos"
    assert main(["demos", "--task", TASK, "--episodes", "2", "--seed", "0", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["task"] == TASK and summary["robot"] == "panda" and summary["episodes"] == 2
    assert summary["successes"] == 2
    demos = load_demos(out)
    assert demos.task == TASK and demos.robot == "panda" and len(demos.episodes) == 2
    episode = demos.episodes[0]
    # (q, q_dot) are exact Euler pairs of the loop's integration.
    np.testing.assert_allclose(episode.q[1:], episode.q[:-1] + 0.01 * episode.qdot[:-1], atol=1e-9)
    assert np.abs(episode.qdot).max() > 0.05, "the expert moves the arm"


def test_bench_command_reports_the_figures(capsys):
    assert main(["bench", "--task", TASK, "--seconds", "0.3", "--unpaced", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("tick_p50_us", "tick_p99_us", "physics_p50_us", "tick_over_physics_p50"):
        assert result[key] > 0
    assert result["ticks"] == 30 and result["map"] == "joint_ms"
    assert "real_time_factor" in result and "deadline_misses" in result
