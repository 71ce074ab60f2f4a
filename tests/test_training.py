"""Training (split, seeds, learning) and checkpoints (round trips, errors)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from models import ACTION_MAPS, CheckpointError, load_action_map, make_action_map, save_action_map
from models.base import trained_map_names
from models.checkpoint import read_checkpoint
from models.learned.synthetic import save_synthetic_demos, synthetic_demo_set
from models.training import demo_hash, split_episodes, train_action_map
from server.cli import main
from server.kernel.errors import DemonstrationError
from server.sim.demos import load_demos

LEARNED = trained_map_names()
#: Each trained map's tiny network and schedule (its registry entry's ``tiny_config``).
TINY_CONFIGS = {name: ACTION_MAPS.get(name).tiny_config for name in LEARNED}


@pytest.fixture(scope="module")
def demos():
    return synthetic_demo_set(n_episodes=8, ticks_per_phase=100, seed=11)


@pytest.fixture(scope="module")
def tiny(demos):
    """One tiny trained map of each kind (40 epochs, one seed)."""
    return {name: train_action_map(name, demos, config=TINY_CONFIGS[name], seeds=1, epochs=40) for name in LEARNED}


# -- the split --------------------------------------------------------------------------------------


def test_validation_split_is_by_whole_episodes_and_seeded():
    train, val = split_episodes(10, 0.2, seed=4)
    assert len(val) == 2 and len(train) == 8
    assert sorted(train + val) == list(range(10))
    assert split_episodes(10, 0.2, seed=4) == (train, val)
    assert split_episodes(10, 0.2, seed=5) != (train, val)
    assert split_episodes(3, 0.0, seed=0) == ([0, 1, 2], [])
    with pytest.raises(DemonstrationError) as info:
        split_episodes(1, 0.2, seed=0)
    assert str(info.value) == (
        "validation by episode needs at least 2 episodes, got 1; record more demonstrations or pass --val-fraction 0"
    )


def test_validation_ticks_are_exactly_the_held_out_episodes(demos, tiny):
    result = tiny["scl"]
    assert result.n_val_tuples == sum(demos.episodes[i].n_ticks for i in result.val_episodes)
    assert result.n_train_tuples + result.n_val_tuples == sum(e.n_ticks for e in demos.episodes)
    assert not set(result.train_episodes) & set(result.val_episodes)


# -- learning ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", [name for name in LEARNED if not ACTION_MAPS.get(name).closed_form])
def test_training_lowers_the_loss(demos, name):
    result = train_action_map(name, demos, config=TINY_CONFIGS[name], seeds=1, epochs=15)
    from models.base import ACTION_MAPS
    from models.training import speed_scale, stack_episodes

    # The loss of the untrained network (seed 0 initial weights) on the same tuples, for reference.
    cls = ACTION_MAPS.get(name)
    q, qdot = stack_episodes(demos, result.train_episodes)
    config = cls.config_class(**{**TINY_CONFIGS[name], "epochs": 1})
    import torch

    from models.learned import nets

    params = nets.to_torch(cls.init_params(7, config, np.random.default_rng(0)), "float32")
    x = torch.as_tensor(q - q.mean(axis=0), dtype=torch.float32)
    y = torch.as_tensor(qdot / speed_scale(qdot, 95.0), dtype=torch.float32)
    with torch.no_grad():
        initial = float(cls.training_loss(nets.torch_ops(), params, x, y, config))
    assert result.train_loss < initial - 0.5 * abs(initial) if name != "dpc" else result.train_loss < initial - 10.0


def test_state_conditioned_maps_reconstruct_held_out_velocities_better_than_pca(tiny):
    """The thesis's argument for state conditioning (§4.1.1): on a multi-phase task one
    state-conditioned mode beats one global PCA mode (two components) on held-out episodes."""
    pca = tiny["pca"].val_relative_error
    assert pca > 0.3  # two global components cannot follow both phases
    for name in ("scl", "dpc"):
        assert tiny[name].val_relative_error < 0.6 * pca, (name, tiny[name].val_relative_error, pca)
    # ... and every trained map beats the trivial zero-velocity predictor (relative error 1).
    for name in LEARNED:
        assert tiny[name].val_relative_error < 0.7, name


def test_the_best_of_k_seeds_by_validation_loss_is_kept(demos):
    result = train_action_map("cae", demos, config=TINY_CONFIGS["cae"], seeds=3, seed=5, epochs=3)
    assert [s.seed for s in result.seeds] == [5, 6, 7]
    best = min(result.seeds, key=lambda s: s.val_loss)
    assert result.best_seed == best.seed
    assert result.val_loss == best.val_loss
    assert len({s.val_loss for s in result.seeds}) == 3  # the seeds really differ


def test_training_is_deterministic_for_a_seed(demos):
    a = train_action_map("noah", demos, config=TINY_CONFIGS["noah"], seeds=1, seed=2, epochs=2)
    b = train_action_map("noah", demos, config=TINY_CONFIGS["noah"], seeds=1, seed=2, epochs=2)
    for key, value in a.action_map.export_weights().items():
        np.testing.assert_array_equal(value, b.action_map.export_weights()[key])


def test_speed_at_full_deflection_is_the_95th_percentile_demonstrated_speed(demos, tiny):
    from models.training import stack_episodes

    _, qdot = stack_episodes(demos, tiny["scl"].train_episodes)
    expected = np.percentile(np.linalg.norm(qdot, axis=1), 95)
    scl = tiny["scl"].action_map
    assert scl.normalisation.speed_scale == pytest.approx(expected)
    q = demos.episodes[0].q[0]
    assert np.linalg.norm(scl.velocity(q, np.array([0.6, 0.8]), 0)) == pytest.approx(expected)


def test_engineered_maps_train_to_their_config(demos, tmp_path):
    result = train_action_map("joint_ms", demos, config={"joint_speed": 0.4}, seeds=2)
    assert result.best_seed is None and result.train_loss is None
    path = save_action_map(result.action_map, tmp_path / "joint.pt", task=demos.task, training=result.metadata())
    payload = read_checkpoint(path)
    assert payload["weights"] == {} and payload["config"] == {"joint_speed": 0.4}
    loaded = load_action_map(path)
    q = demos.episodes[0].q[3]
    np.testing.assert_array_equal(loaded.velocity(q, np.array([1.0, 0.0]), 1), result.action_map.velocity(q, np.array([1.0, 0.0]), 1))


def test_demo_hash_changes_with_the_data(demos):
    other = synthetic_demo_set(n_episodes=8, ticks_per_phase=100, seed=11)
    assert demo_hash(other) == demo_hash(demos)
    other.episodes[3].qdot[5, 2] += 1e-9
    assert demo_hash(other) != demo_hash(demos)


# -- checkpoints ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", LEARNED)
def test_checkpoint_round_trip_gives_identical_outputs(tiny, demos, tmp_path, name):
    result = tiny[name]
    path = save_action_map(result.action_map, tmp_path / f"{name}.pt", task=demos.task, training=result.metadata())
    loaded = load_action_map(path, robot="panda")
    assert type(loaded) is type(result.action_map)
    assert (loaded.state_dim, loaded.n_modes) == (7, result.action_map.n_modes)
    for q in demos.episodes[2].q[::40]:
        for a in (np.array([0.5, -0.5]), np.array([0.0, 1.0]), np.zeros(2)):
            np.testing.assert_array_equal(loaded.velocity(q, a, 0), result.action_map.velocity(q, a, 0))
    payload = read_checkpoint(path)
    assert payload["map"] == name and payload["robot"] == "panda" and payload["task"] == demos.task
    assert payload["state_dim"] == 7 and payload["data_hash"] == demo_hash(demos)
    assert payload["val_loss"] == result.val_loss and payload["train_loss"] == result.train_loss
    assert set(payload["versions"]) == {"teleop_study", "torch", "numpy", "python"}
    assert not any(k.startswith("enc.") for k in payload["weights"])  # the encoder is training-only


def test_default_size_checkpoints_take_kilobytes(tmp_path):
    for name in LEARNED:
        path = save_action_map(make_action_map(name, "panda"), tmp_path / f"{name}.pt")
        assert path.stat().st_size < 400_000, (name, path.stat().st_size)


def test_dpc_mode_count_can_change_at_load_but_the_network_cannot(tiny, tmp_path):
    path = save_action_map(tiny["dpc"].action_map, tmp_path / "dpc.pt")
    assert load_action_map(path, overrides={"n_modes": 3}).n_modes == 3
    with pytest.raises(CheckpointError) as info:
        load_action_map(path, overrides={"hidden": [8, 8]})
    assert str(info.value) == (
        f"{path}: ['hidden'] cannot change without retraining a 'dpc' map; fields that can: ['flip_cosine', 'n_modes']"
    )


def test_a_file_that_is_not_a_checkpoint_gets_a_clear_error(tmp_path):
    junk = tmp_path / "notes.pt"
    junk.write_text("hello")
    with pytest.raises(CheckpointError) as info:
        load_action_map(junk)
    assert str(info.value) == (
        f"{junk} is not a teleop-study action-map checkpoint; write one with "
        "`teleop-study train MAP --demos DIR --out FILE`"
    )
    import torch

    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(CheckpointError, match="is not a teleop-study action-map checkpoint"):
        load_action_map(other)
    missing = tmp_path / "missing.pt"
    with pytest.raises(CheckpointError) as info:
        load_action_map(missing)
    assert str(info.value) == f"{missing}: no such checkpoint file"


def test_a_checkpoint_for_another_robot_gets_a_clear_error(tiny, tmp_path):
    path = save_action_map(tiny["scl"].action_map, tmp_path / "scl.pt")
    with pytest.raises(CheckpointError) as info:
        load_action_map(path, robot="gen3_lite")
    assert str(info.value) == (
        f"{path} holds a 'scl' map for robot 'panda', not for robot 'gen3_lite'; train one on 'gen3_lite' demonstrations"
    )


def test_a_newer_checkpoint_format_is_refused(tiny, tmp_path):
    import torch

    path = save_action_map(tiny["pca"].action_map, tmp_path / "pca.pt")
    payload = torch.load(path, weights_only=True)
    payload["format_version"] = 2
    torch.save(payload, path)
    with pytest.raises(CheckpointError) as info:
        load_action_map(path)
    assert str(info.value) == f"{path} is a version 2 checkpoint; this teleop-study reads version 1"


# -- the command -----------------------------------------------------------------------------------------


def test_train_command_writes_a_checkpoint_and_reports_json(tmp_path, capsys):
    demo_dir = tmp_path / "demos"
    save_synthetic_demos(demo_dir, n_episodes=5, ticks_per_phase=60, seed=1)
    out = tmp_path / "maps" / "dpc.pt"
    code = main([
        "train", "dpc", "--demos", str(demo_dir), "--out", str(out), "--epochs", "3", "--seeds", "2",
        "--seed", "4", "--val-fraction", "0.4", "--set", "hidden=[16,16]", "--set", "n_modes=2", "--json",
    ])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["map"] == "dpc" and summary["n_modes"] == 2 and summary["best_seed"] in (4, 5)
    assert [s["seed"] for s in summary["seeds"]] == [4, 5] and len(summary["val_episodes"]) == 2
    loaded = load_action_map(out)
    assert loaded.config.hidden == (16, 16) and loaded.config.epochs == 3
    assert summary["data_hash"] == demo_hash(load_demos(demo_dir))


def test_train_command_errors_are_one_line(tmp_path, capsys):
    code = main(["train", "scl", "--demos", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.pt")])
    assert code == 2
    assert capsys.readouterr().err == (
        f"error: {tmp_path / 'nowhere'} is not a demonstration directory: {tmp_path / 'nowhere' / 'manifest.json'} is missing\n"
    )
    demo_dir = tmp_path / "demos"
    save_synthetic_demos(demo_dir, n_episodes=2, ticks_per_phase=20)
    code = main(["train", "scl", "--demos", str(demo_dir), "--out", str(tmp_path / "x.pt"), "--set", "hidden=[0]"])
    assert code == 2
    assert capsys.readouterr().err == (
        "error: invalid config for action map 'scl': hidden must be a list of positive layer widths, got (0,)\n"
    )
