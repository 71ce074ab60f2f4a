"""Contract tests over every registered action map on every registered robot.

Every map: shapes and finiteness, determinism, a mode count with labels, and the properties its
design claims (``zero_drift``, ``odd``, ``linear``), checked at seeded random states. Every map's
registry entry says whether it runs on a checkpoint; every one that does trains on its
``tiny_config`` and round-trips a checkpoint.
"""

from __future__ import annotations

import numpy as np
import pytest

from models import ACTION_MAPS, action_map_names, make_action_map
from models.base import ActionMap, trained_map_names
from server.kernel.errors import ConfigError
from server.sim.kinematics import robot_info
from server.sim.robots import robot_names

PAIRS = [(name, robot) for name in action_map_names() for robot in robot_names()]


def build(name: str, robot: str) -> ActionMap:
    return make_action_map(name, robot)


def random_states(robot: str, count: int, seed: int) -> np.ndarray:
    """States inside the joint limits, away from them by 0.1 rad, shape (count, n)."""
    info = robot_info(robot)
    rng = np.random.default_rng(seed)
    lo, hi = info.q_lower + 0.1, info.q_upper - 0.1
    # Mix the home pose's neighbourhood (where tasks are done) with the whole workspace.
    near = info.q_home + rng.normal(0.0, 0.3, (count // 2, info.n_joints))
    far = rng.uniform(lo, hi, (count - count // 2, info.n_joints))
    return np.clip(np.vstack([near, far]), lo, hi)


def random_actions(count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (count, 2))
    norms = np.maximum(1.0, np.linalg.norm(actions, axis=1, keepdims=True))
    return actions / norms


def test_engineered_baselines_are_registered():
    assert {"cartesian_ms", "joint_ms"} <= set(action_map_names())


@pytest.mark.parametrize(("name", "robot"), PAIRS)
def test_shapes_finiteness_and_modes(name, robot):
    action_map = build(name, robot)
    n = robot_info(robot).n_joints
    assert action_map.name == name
    assert action_map.state_dim == n
    assert action_map.n_modes >= 1
    assert len(action_map.mode_labels()) == action_map.n_modes
    for state, action in zip(random_states(robot, 10, 0), random_actions(10, 1)):
        for mode in range(action_map.n_modes):
            velocity = action_map.velocity(state, action, mode)
            assert isinstance(velocity, np.ndarray) and velocity.shape == (n,)
            assert np.isfinite(velocity).all()


@pytest.mark.parametrize(("name", "robot"), PAIRS)
def test_deterministic(name, robot):
    states, actions = random_states(robot, 8, 2), random_actions(8, 3)

    def outputs(action_map: ActionMap) -> np.ndarray:
        action_map.reset()
        return np.array(
            [action_map.velocity(s, a, m % action_map.n_modes) for m, (s, a) in enumerate(zip(states, actions))]
        )

    first = build(name, robot)
    np.testing.assert_array_equal(outputs(first), outputs(first))
    np.testing.assert_array_equal(outputs(first), outputs(build(name, robot)))


@pytest.mark.parametrize(("name", "robot"), PAIRS)
def test_claimed_properties_hold(name, robot):
    action_map = build(name, robot)
    states, actions, others = random_states(robot, 12, 4), random_actions(12, 5), random_actions(12, 6)
    for state, action, other in zip(states, actions, others):
        for mode in range(action_map.n_modes):
            f = lambda a: action_map.velocity(state, np.asarray(a, dtype=float), mode)  # noqa: E731
            if "zero_drift" in action_map.claims:
                np.testing.assert_allclose(f([0.0, 0.0]), 0.0, atol=1e-9)
            if "odd" in action_map.claims:
                np.testing.assert_allclose(f(-action), -f(action), atol=1e-9)
            if "linear" in action_map.claims:
                np.testing.assert_allclose(f(0.3 * action + 0.5 * other), 0.3 * f(action) + 0.5 * f(other), atol=1e-9)


@pytest.mark.parametrize("robot", robot_names())
def test_joint_ms_drives_two_joints_per_mode(robot):
    action_map = make_action_map("joint_ms", robot, {"joint_speed": 0.5})
    n = robot_info(robot).n_joints
    assert action_map.n_modes == (n + 1) // 2
    velocity = action_map.velocity(np.zeros(n), np.array([1.0, -0.5]), 1)
    expected = np.zeros(n)
    expected[2], expected[3] = 0.5, -0.25
    np.testing.assert_allclose(velocity, expected)


@pytest.mark.parametrize("robot", robot_names())
@pytest.mark.parametrize(
    ("mode_set", "n_modes"), [("xy_zyaw_rollpitch", 3), ("six_axis", 6), ("translation_rotation", 3)]
)
def test_cartesian_modes_move_the_end_effector_as_labelled(robot, mode_set, n_modes):
    action_map = make_action_map("cartesian_ms", robot, {"mode_set": mode_set, "rotation_frame": "world"})
    assert action_map.n_modes == n_modes
    q = robot_info(robot).q_home
    jacobian = action_map.ik.kinematics.ee_jacobian(q)
    for mode in range(n_modes):
        for action in (np.array([1.0, 0.0]), np.array([0.0, 1.0])):
            desired = action_map.twist(q, action, mode)
            achieved = jacobian @ action_map.velocity(q, action, mode)
            if not desired.any():
                np.testing.assert_allclose(achieved, 0.0, atol=1e-12)
                continue
            # Damped least squares trades a little magnitude for smoothness: the achieved twist
            # points the way it was asked to and reaches most of the commanded speed.
            cosine = desired @ achieved / np.linalg.norm(desired) / np.linalg.norm(achieved)
            assert cosine > 0.99, (mode, action, desired, achieved)
            assert 0.8 < np.linalg.norm(achieved) / np.linalg.norm(desired) <= 1.0 + 1e-9


def test_xy_mode_pushes_forward_away_from_the_base():
    action_map = make_action_map("cartesian_ms", "panda")
    q = robot_info("panda").q_home
    twist = action_map.ik.kinematics.ee_jacobian(q) @ action_map.velocity(q, np.array([0.0, 1.0]), 0)
    assert twist[0] > 0.1 and abs(twist[1]) < 0.01 and abs(twist[2]) < 0.01
    twist = action_map.ik.kinematics.ee_jacobian(q) @ action_map.velocity(q, np.array([1.0, 0.0]), 0)
    assert twist[1] < -0.1, "pushing right moves the gripper to the robot's right (-y)"


def test_ik_leans_on_free_joints_near_a_limit():
    action_map = make_action_map("cartesian_ms", "panda")
    q = robot_info("panda").q_home.copy()
    free = action_map.velocity(q, np.array([0.0, 1.0]), 0)
    q_limit = q.copy()
    q_limit[3] = robot_info("panda").q_upper[3] - 0.01  # elbow nearly straight
    limited = action_map.velocity(q_limit, np.array([0.0, 1.0]), 0)
    assert abs(limited[3]) < 0.2 * abs(free[3]) + 1e-6


def test_unknown_map_and_bad_config_are_clear_errors():
    with pytest.raises(KeyError, match=r"unknown action map 'nope'; known action maps: .*cartesian_ms.*joint_ms"):
        make_action_map("nope", "panda")
    with pytest.raises(ConfigError, match=r"unknown config field\(s\) \['speed'\] for action map 'joint_ms'"):
        make_action_map("joint_ms", "panda", {"speed": 1.0})
    with pytest.raises(ConfigError, match=r"unknown mode_set 'xyz'; valid: \['six_axis', 'translation_rotation', 'xy_zyaw_rollpitch'\]"):
        make_action_map("cartesian_ms", "panda", {"mode_set": "xyz"})
    with pytest.raises(ConfigError, match="joint_speed must be a positive finite number"):
        make_action_map("joint_ms", "panda", {"joint_speed": float("nan")})



@pytest.mark.parametrize(("name", "robot"), PAIRS)
def test_a_map_without_history_answers_the_same_whatever_came_before(name, robot):
    # The simulated participant probes a map without history directly and copies one with it.
    action_map = build(name, robot)
    assert action_map.has_history == (name == "dpc"), "only DPC's sign guard keeps history"
    if action_map.has_history:
        return
    states, actions = random_states(robot, 6, 2), random_actions(6, 3)
    first = action_map.velocity(states[0], actions[0], 0)
    for state, action in zip(states[1:], actions[1:]):
        action_map.velocity(state, action, action_map.n_modes - 1)
    np.testing.assert_array_equal(action_map.velocity(states[0], actions[0], 0), first)


# -- the registry entry: what the protocols, the training and the checkpoints read off each map ------


@pytest.mark.parametrize("name", action_map_names())
def test_registry_entry_says_whether_the_map_needs_a_checkpoint(name):
    from models.learned import LearnedActionMap
    from server.protocols import registered_names

    cls = ACTION_MAPS.get(name)
    assert isinstance(cls.requires_checkpoint, bool)
    assert cls.requires_checkpoint == issubclass(cls, LearnedActionMap), "learned maps, and only they, run on weights"
    assert registered_names().maps[name].needs_checkpoint is cls.requires_checkpoint
    if cls.requires_checkpoint:
        assert isinstance(cls.tiny_config, dict), f"{name} needs a tiny_config for the training contract tests"
        cls.config_class(**cls.tiny_config)  # valid fields and values
    else:
        assert cls.tiny_config is None


@pytest.fixture(scope="module")
def tiny_demos():
    from models.learned.synthetic import synthetic_demo_set

    return synthetic_demo_set(n_episodes=4, ticks_per_phase=60, seed=5)


@pytest.mark.parametrize("name", trained_map_names())
def test_every_trained_map_trains_on_its_tiny_config_and_round_trips_a_checkpoint(name, tiny_demos, tmp_path):
    from models import load_action_map, save_action_map
    from models.training import train_action_map

    result = train_action_map(name, tiny_demos, config=ACTION_MAPS.get(name).tiny_config, seeds=1, epochs=2)
    trained = result.action_map
    assert trained.trained and trained.name == name and trained.state_dim == 7
    assert np.isfinite(result.train_loss)
    loaded = load_action_map(save_action_map(trained, tmp_path / f"{name}.pt"), robot="panda")
    for state, action in zip(tiny_demos.episodes[0].q[::30], random_actions(4, 7)):
        trained.reset()
        loaded.reset()
        np.testing.assert_array_equal(loaded.velocity(state, action, 0), trained.velocity(state, action, 0))
