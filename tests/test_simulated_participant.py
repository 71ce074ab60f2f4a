"""Simulated participants: they drive only the stick and buttons, finish tasks through the map,
are reproducible from their seed, and screen a map against cartesian_ms."""

from __future__ import annotations

import json

import numpy as np
import pytest

from models import make_action_map
from server.cli import main
from server.control.loop import ControlLoop, LoopConfig
from server.control.simulated_participant import ParticipantSkill, SimulatedParticipant, run_simulated_trial
from server.sim.scene import Scene
from server.sim.tasks import task_names


def trial(task: str, map_name: str, seed: int, skill: ParticipantSkill | None = None, limit: float | None = None):
    scene = Scene(task)
    loop = ControlLoop(
        scene, make_action_map(map_name, scene.robot_name), config=LoopConfig(time_limit_s=limit), seed=seed
    )
    return run_simulated_trial(loop, seed=seed, skill=skill)


@pytest.mark.parametrize(("task", "seed"), [("pick_place", 0), ("barrier", 1)])
def test_finishes_a_task_with_cartesian_mode_switching(task, seed):
    result = trial(task, "cartesian_ms", seed)
    assert result.success and result.end_reason == "success"
    assert result.mode_switches >= 2, "the task needs more than one mode, so the participant switched"
    assert all(result.loop.status.subtasks.values())


@pytest.mark.parametrize("task", task_names())
def test_finishes_every_shipped_task_with_cartesian_mode_switching_often(task):
    # Two of three participants within the task's own time limit is often enough to screen with.
    successes = []
    for seed in (0, 1, 2):
        successes.append(trial(task, "cartesian_ms", seed).success)
        if sum(successes) == 2:
            break
    assert sum(successes) >= 2, f"{task}: successes {successes}"


def test_only_the_stick_and_buttons_are_used():
    scene = Scene("pick_place")
    loop = ControlLoop(scene, make_action_map("cartesian_ms", "panda"), seed=2)
    participant = SimulatedParticipant(loop, seed=2)
    loop.start_trial()
    for _ in range(300):
        command = participant.command()
        assert -1.0 <= min(command.axes) and max(command.axes) <= 1.0
        loop.tick(command)  # no joint_velocity: everything goes through the action map
    ticks = loop.ticks()
    assert np.abs(ticks["axis_0"]).max() > 0.1 or np.abs(ticks["axis_1"]).max() > 0.1
    assert ticks["button_mode"].sum() >= 1


def test_reproducible_from_the_seed_and_varied_across_seeds():
    first = trial("pick_place", "cartesian_ms", 3, limit=4.0).loop.ticks()
    again = trial("pick_place", "cartesian_ms", 3, limit=4.0).loop.ticks()
    other = trial("pick_place", "cartesian_ms", 4, limit=4.0).loop.ticks()
    np.testing.assert_array_equal(first["axis_0"], again["axis_0"])
    np.testing.assert_array_equal(first["q_0"], again["q_0"])
    assert not np.array_equal(first["axis_0"], other["axis_0"])


def test_reaction_delay_shifts_the_input():
    quick = trial("pick_place", "cartesian_ms", 5, ParticipantSkill(reaction_delay_s=0.0), limit=2.0)
    slow = trial("pick_place", "cartesian_ms", 5, ParticipantSkill(reaction_delay_s=0.5), limit=2.0)
    first_move = lambda r: int(np.argmax(np.hypot(r.loop.ticks()["axis_0"], r.loop.ticks()["axis_1"]) > 0))  # noqa: E731
    assert first_move(slow) - first_move(quick) == 50


def test_a_stuck_participant_resets():
    # joint_ms at a crawl makes no visible progress: the participant gives up and resets.
    scene = Scene("pick_place")
    loop = ControlLoop(scene, make_action_map("joint_ms", "panda", {"joint_speed": 0.001}), seed=0,
                       config=LoopConfig(time_limit_s=8.0))
    result = run_simulated_trial(loop, seed=0, skill=ParticipantSkill(stuck_after_s=2.0))
    assert not result.success and result.resets_voluntary >= 1


def test_screen_command_compares_with_cartesian_ms(capsys):
    code = main(["screen", "joint_ms", "--task", "pick_place", "--participants", "1", "--time-limit", "20", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["map"] == "joint_ms" and report["baseline"] == "cartesian_ms"
    assert report["baseline_result"]["success_rate"] == 1.0
    assert report["map_result"]["trials"] == 1
    assert set(report["map_result"]) >= {"success_rate", "mean_time_s", "mean_mode_switches", "success_std"}


def test_screen_refuses_an_unknown_map(capsys):
    assert main(["screen", "no_such_map", "--task", "pick_place"]) == 2
    assert "is neither a checkpoint file nor a registered map" in capsys.readouterr().err


def test_screens_a_trained_dpc_map_against_cartesian_ms(tmp_path, capsys):
    # The researcher's path: demonstrations, a trained DPC map, then the screen before a study.
    demos, checkpoint = tmp_path / "demos", tmp_path / "dpc.pt"
    assert main(["demos", "--task", "pick_place", "--episodes", "10", "--seed", "0", "--out", str(demos)]) == 0
    assert main(["train", "dpc", "--demos", str(demos), "--out", str(checkpoint), "--epochs", "150", "--seeds", "1"]) == 0
    capsys.readouterr()
    assert main(["screen", str(checkpoint), "--task", "pick_place", "--participants", "3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["map"] == "dpc" and report["baseline"] == "cartesian_ms"
    assert report["map_result"]["trials"] == 3
    assert round(report["map_result"]["success_rate"] * 3) >= 1, report["map_result"]  # the rate is rounded
    assert report["baseline_result"]["success_rate"] == 1.0


def test_the_participant_expects_the_arm_to_stop_at_its_joint_limits():
    scene = Scene("pick_place")
    loop = ControlLoop(scene, make_action_map("joint_ms", "panda"), seed=0)
    participant = SimulatedParticipant(loop, seed=0)
    lower, upper = participant.world.q_limits
    q = loop.q_target.copy()
    q[0] = lower[0]  # the first joint at the stop the loop keeps it from passing
    predicted = [participant._predict(q, np.array([s, 0.0]), 0) for s in (1.0, -1.0)]
    assert min(p[0] for p in predicted) == lower[0], "no motion is expected beyond the limit"
    assert max(p[0] for p in predicted) > lower[0] + 0.01, "the other way the joint moves"
    assert all(np.all(p >= lower) and np.all(p <= upper) for p in predicted)


def test_the_participant_probes_a_copy_of_a_map_with_history_and_never_the_loops(monkeypatch):
    # A map with history (DPC's sign guard) must see the loop's ticks only, not the probes.
    stateless = ControlLoop(Scene("pick_place"), make_action_map("cartesian_ms", "panda"), seed=1)
    assert SimulatedParticipant(stateless, seed=1).world.probe_map() is stateless.action_map
    scene = Scene("pick_place")
    action_map = make_action_map("dpc", "panda")
    assert action_map.has_history
    loop = ControlLoop(scene, action_map, seed=1)
    participant = SimulatedParticipant(loop, seed=1)
    callers = []
    real = type(action_map).velocity

    def counted(self, *args):
        callers.append(self is action_map)
        return real(self, *args)

    monkeypatch.setattr(type(action_map), "velocity", counted)
    loop.start_trial()
    for _ in range(200):
        loop.tick(participant.command())
    assert participant.log.decisions > 5 and len(callers) > 500, "the participant probed copies"
    assert sum(callers) == 200, "the loop's own map is called once per tick, never by the probes"
