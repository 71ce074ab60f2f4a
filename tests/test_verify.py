"""``teleop-study verify``: checks before deployment pass good maps and fail broken ones."""

from __future__ import annotations

import json

import numpy as np
import pytest

from models import ActionMap, load_action_map, make_action_map, save_action_map
from models.base import ACTION_MAPS, trained_map_names
from models.learned import CAEMap, SCLMap
from models.learned.synthetic import save_synthetic_demos
from models.training import train_action_map
from models.verify import verify_action_map
from server.cli import main
from server.sim.demos import load_demos

FAST = dict(max_states=12, n_actions=4, reversal_steps=20, n_reversals=4)


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos")
    save_synthetic_demos(path, n_episodes=6, ticks_per_phase=80, seed=5)
    return path


@pytest.fixture(scope="module")
def demos(demo_dir):
    return load_demos(demo_dir)


@pytest.fixture(scope="module")
def trained(demos):
    return {
        name: train_action_map(name, demos, config=ACTION_MAPS.get(name).tiny_config, seeds=1, epochs=25)
        for name in trained_map_names()
    }


def by_name(report):
    return {check.name: check for check in report.checks}


class OddClaimingCAE(CAEMap):
    """A CAE whose class claims what a CAE cannot do (deliberately broken; not registered)."""

    claims = frozenset({"zero_drift", "odd"})


class BiasedSCL(SCLMap):
    """An SCL whose output gains a constant bias (deliberately broken; not registered)."""

    name = "biased_scl"

    def decode(self, ops, params, x_n, a_n, mode):
        return super().decode(ops, params, x_n, a_n, mode) + 0.05


class RotatingField(ActionMap):
    """f(x, a) = s (a₀ u(θ) + a₁ w(θ)), θ = k x₀, with u, w the rotating orthonormal pair in the
    plane of joints 1-2: odd and linear, ‖f‖ = s‖a‖ and ‖∂f/∂x‖ = s k ‖a‖ exactly."""

    name = "rotating_field"
    claims = frozenset({"zero_drift", "odd", "linear"})
    speed, rate = 0.8, 3.0

    @property
    def state_dim(self) -> int:
        return 7

    @property
    def n_modes(self) -> int:
        return 1

    def velocity(self, state, action, mode):
        theta = self.rate * state[0]
        out = np.zeros(7)
        out[:2] = self.speed * (action[0] * np.array([np.cos(theta), np.sin(theta)])
                                + action[1] * np.array([-np.sin(theta), np.cos(theta)]))
        return out


@pytest.mark.parametrize("name", ["pca", "scl", "dpc", "noah"])
def test_verify_passes_maps_that_keep_their_claims(trained, demos, name):
    report = verify_action_map(trained[name].action_map, demos, **FAST)
    assert not report.failed, report.format()
    checks = by_name(report)
    for claimed in ("zero_drift", "odd", "reversibility", "finite"):
        assert checks[claimed].status == "PASS"
    assert checks["zero_drift"].values["max_drift_rad_s"] == 0.0
    assert checks["odd"].values["max_residual_rad_s"] == 0.0
    if name != "noah":
        assert checks["linear"].status == "PASS" and checks["monotone"].status == "PASS"
    assert report.format().endswith("result: PASS — every property the map claims holds on these states")


def test_verify_passes_an_engineered_map(demos):
    report = verify_action_map(make_action_map("joint_ms", "panda"), demos, **FAST)
    assert not report.failed, report.format()
    controllability = by_name(report)["controllability"].values
    assert controllability["min_rank"] == 7 and controllability["fraction_rank_n"] == 1.0  # 4 modes span q


def test_cae_drift_is_reported_without_failing_and_ae_loss_is_closer_to_odd(trained, demos):
    cae = verify_action_map(trained["cae"].action_map, demos, **FAST)
    ae = verify_action_map(trained["ae_loss"].action_map, demos, **FAST)
    assert not cae.failed and not ae.failed
    cae_checks, ae_checks = by_name(cae), by_name(ae)
    assert cae_checks["zero_drift"].status == "info" and not cae_checks["zero_drift"].claimed
    assert cae_checks["zero_drift"].values["max_drift_rad_s"] > 0.05
    assert ae_checks["zero_drift"].values["mean_drift_rad_s"] < cae_checks["zero_drift"].values["mean_drift_rad_s"] / 5
    assert ae_checks["odd"].values["relative_residual"] < cae_checks["odd"].values["relative_residual"] / 3
    assert "Corollary 7.1" in cae_checks["reversibility"].summary


def test_verify_fails_a_cae_that_claims_oddness(trained, demos):
    cae = trained["cae"].action_map
    broken = OddClaimingCAE.from_trained("panda", cae.config, cae.export_weights(), cae.normalisation)
    report = verify_action_map(broken, demos, **FAST)
    assert report.failed
    checks = by_name(report)
    assert checks["zero_drift"].status == "FAIL" and checks["odd"].status == "FAIL"
    assert checks["finite"].status == "PASS"
    assert "result: FAIL — the map violates what its design claims: zero drift, oddness" in report.format()


def test_verify_fails_a_linear_map_whose_output_has_a_bias(trained, demos):
    scl = trained["scl"].action_map
    broken = BiasedSCL.from_trained("panda", scl.config, scl.export_weights(), scl.normalisation)
    checks = by_name(verify_action_map(broken, demos, **FAST))
    # A bias of 0.05 in normalised units is 0.05 x speed_scale [rad/s] in every joint.
    assert checks["zero_drift"].values["max_drift_rad_s"] == pytest.approx(0.05 * np.sqrt(7) * scl.normalisation.speed_scale)
    assert {checks[n].status for n in ("zero_drift", "odd", "linear")} == {"FAIL"}


def test_theorem_7_bound_uses_the_step_the_speed_and_the_lipschitz_constant(demos):
    field = RotatingField("panda")
    report = verify_action_map(field, demos, max_states=12, n_actions=4, reversal_steps=30, n_reversals=3)
    check = by_name(report)["reversibility"]
    assert check.status == "PASS"
    assert check.values["nu_s"] == 0.01 and check.values["T_steps"] == 30
    for sequence in check.values["sequences"]:
        assert sequence["M_rad_s"] == pytest.approx(field.speed, rel=1e-9)  # M = max ‖f‖ = s‖a‖, ‖a‖ = 1
        assert sequence["L_per_s"] == pytest.approx(field.speed * field.rate, rel=1e-6)  # L = s k
        expected = 0.01 * field.speed * np.expm1(30 * field.speed * field.rate * 0.01)
        assert sequence["bound_rad"] == pytest.approx(expected, rel=1e-6)
        # The Euler round trip really drifts, and by no more than the bound.
        assert 1e-6 < sequence["error_rad"] <= sequence["bound_rad"]
    lipschitz = by_name(report)["lipschitz"].values["lipschitz_estimate_per_s"]
    assert lipschitz == pytest.approx(field.speed * field.rate, rel=1e-3)


def test_a_constant_map_reverses_exactly(trained, demos):
    check = by_name(verify_action_map(trained["pca"].action_map, demos, **FAST))["reversibility"]
    for sequence in check.values["sequences"]:
        assert sequence["L_per_s"] == 0.0 and sequence["bound_rad"] == 0.0
        assert sequence["error_rad"] < 1e-12


def test_controllability_reports_the_rank_of_the_stacked_mode_matrix(trained, demos):
    dpc = trained["dpc"].action_map
    three = type(dpc).from_trained("panda", dict(dpc.config_dict(), n_modes=3), dpc.export_weights(), dpc.normalisation)
    values = by_name(verify_action_map(three, demos, **FAST))["controllability"].values
    assert values["columns"] == 6 and values["min_rank"] == values["max_rank"] == 6
    assert values["fraction_rank_n"] == 0.0 and values["condition_max"] == pytest.approx(1.0)


class DeadZone(RotatingField):
    """Axis 1 does nothing where joint 1 is above its median demonstrated value."""

    threshold = 0.0

    def velocity(self, state, action, mode):
        if state[0] > self.threshold:
            action = np.array([action[0], 0.0])
        return super().velocity(state, action, mode)


def test_controllability_warns_when_the_rank_drops_at_visited_states(demos):
    field = DeadZone("panda")
    q0 = np.concatenate([e.q[:, 0] for e in demos.episodes])
    field.threshold = float(np.median(q0))
    check = by_name(verify_action_map(field, demos, **FAST))["controllability"]
    assert check.status == "warn" and check.values["min_rank"] == 1 and check.values["max_rank"] == 2
    assert check.values["states_with_rank_drop"] > 0


def test_verify_command_exit_status_text_and_json(trained, demo_dir, tmp_path, capsys, monkeypatch):
    result = trained["scl"]
    good = save_action_map(result.action_map, tmp_path / "scl.pt", task=result.task, training=result.metadata())
    assert main(["verify", str(good), "--demos", str(demo_dir), "--states", "10", "--reversal-steps", "10"]) == 0
    text = capsys.readouterr().out
    episodes = ", ".join(map(str, result.val_episodes))
    assert f"states: 10 demonstration states from episodes {episodes} and 10 perturbed" in text
    assert "result: PASS" in text

    assert main(["verify", str(good), "--demos", str(demo_dir), "--states", "10", "--reversal-steps", "10", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["failed"] is False and report["map_name"] == "scl"
    assert {c["name"] for c in report["checks"]} == {
        "finite", "zero_drift", "odd", "linear", "monotone", "lipschitz", "controllability", "reversibility",
    }

    monkeypatch.setitem(ACTION_MAPS._entries, "biased_scl", BiasedSCL)
    scl = result.action_map
    biased = BiasedSCL.from_trained("panda", scl.config, scl.export_weights(), scl.normalisation)
    bad = save_action_map(biased, tmp_path / "biased.pt", task=result.task)
    assert type(load_action_map(bad)) is BiasedSCL
    assert main(["verify", str(bad), "--demos", str(demo_dir), "--states", "10", "--reversal-steps", "10", "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["failed"] is True
    assert {c["name"] for c in report["checks"] if c["failed"]} >= {"zero_drift", "odd", "linear"}


def test_verify_command_refuses_demonstrations_of_another_robot(trained, tmp_path, capsys):
    other = tmp_path / "kinova"
    save_synthetic_demos(other, robot="gen3_lite", n_joints=6, n_episodes=2, ticks_per_phase=20)
    path = save_action_map(trained["scl"].action_map, tmp_path / "scl.pt")
    assert main(["verify", str(path), "--demos", str(other)]) == 2
    assert capsys.readouterr().err == (
        f"error: {path} holds a 'scl' map for robot 'panda', not for robot 'gen3_lite'; "
        "train one on 'gen3_lite' demonstrations\n"
    )
