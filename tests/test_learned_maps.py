"""Map-specific tests of the learned action maps (the contract over every map lives elsewhere)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models import ACTION_MAPS, make_action_map
from models.base import trained_map_names
from models.learned import DPCMap, SCLMap
from models.learned import nets
from models.learned.lipschitz import SpectralProjector, spectral_norms
from models.learned.pca import principal_components
from models.learned.synthetic import synthetic_demo_set
from models.training import stack_episodes, train_action_map
from server.kernel.errors import ConfigError

N = 7  # the Panda's joints; the synthetic demonstrations use the panda robot name
LEARNED = trained_map_names()


@pytest.fixture(scope="module")
def demos():
    return synthetic_demo_set(n_episodes=6, ticks_per_phase=100, seed=3)


@pytest.fixture(scope="module")
def trained(demos):
    """One tiny trained map of each kind (30 epochs, one seed), by name."""
    return {
        name: train_action_map(name, demos, config=ACTION_MAPS.get(name).tiny_config, seeds=1, epochs=30)
        for name in LEARNED
    }


states = st.lists(st.floats(-2.5, 2.5, allow_nan=False), min_size=N, max_size=N).map(np.array)
actions = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=2, max_size=2).map(np.array)


# -- PCA ---------------------------------------------------------------------------------------------


def test_pca_components_are_the_svd_of_the_raw_uncentred_velocities(demos, trained):
    result = trained["pca"]
    _, qdot = stack_episodes(demos, result.train_episodes)
    _, _, vt = np.linalg.svd(qdot, full_matrices=False)  # raw velocities: no mean subtracted
    components = result.action_map.export_weights()["components"]
    for j in range(4):  # the two phases' planes; the rest is near-degenerate noise
        assert abs(abs(components[:, j] @ vt[j]) - 1.0) < 1e-9, j
    rest = components[:, 4:]
    np.testing.assert_allclose(rest @ rest.T, vt[4:].T @ vt[4:], atol=1e-9)  # same remaining span
    # Centring would change the answer on these demonstrations, so the test can tell them apart.
    _, _, vt_centred = np.linalg.svd(qdot - qdot.mean(axis=0), full_matrices=False)
    assert abs(components[:, 0] @ vt_centred[0]) < 1 - 1e-3


def test_pca_is_not_centred_even_when_the_velocities_have_a_mean():
    rng = np.random.default_rng(0)
    drift = np.array([1.0, 0, 0, 0, 0, 0, 0])
    velocities = drift + 0.1 * rng.normal(size=(500, N))
    components, eigenvalues = principal_components(velocities)
    # The constant part dominates the second moment: the first component is the mean direction.
    assert abs(components[:, 0] @ drift) > 0.99
    assert np.all(np.diff(eigenvalues) <= 1e-12)
    assert np.allclose(eigenvalues.sum(), np.mean(np.sum(velocities**2, axis=1)))


def test_pca_modes_are_consecutive_component_pairs_scaled_to_rad_per_s(demos):
    result = train_action_map("pca", demos, config={"n_modes": 3}, seeds=1)
    pca = result.action_map
    components = pca.export_weights()["components"]
    speed = pca.normalisation.speed_scale
    q = demos.episodes[0].q[10]
    for mode in range(3):
        for axis in range(2):
            e = np.zeros(2)
            e[axis] = 1.0
            np.testing.assert_allclose(pca.velocity(q, e, mode), speed * components[:, 2 * mode + axis], atol=1e-12)
    assert pca.mode_labels() == ["PC 1-2", "PC 3-4", "PC 5-6"]


# -- exact properties (hypothesis) -------------------------------------------------------------------


@pytest.mark.parametrize("name", ["pca", "scl", "dpc", "noah"])
@settings(max_examples=40, deadline=None)
@given(state=states, action=actions)
def test_zero_drift_and_exact_oddness(trained, name, state, action):
    action_map = trained[name].action_map
    for mode in range(action_map.n_modes):
        action_map.reset()
        assert np.array_equal(action_map.velocity(state, np.zeros(2), mode), np.zeros(N))
        forward = action_map.velocity(state, action, mode)
        backward = action_map.velocity(state, -action, mode)
        assert np.array_equal(backward, -forward)


@settings(max_examples=40, deadline=None)
@given(state=states, action=actions, scale=st.floats(0.0, 1.0))
def test_noah_is_exactly_odd_for_untrained_and_trained_weights_and_both_backends(trained, state, action, scale):
    for noah in (make_action_map("noah", "panda"), trained["noah"].action_map):
        for backend in ("numpy", "torch"):
            m = noah.with_backend(backend)
            a = scale * action
            assert np.array_equal(m.velocity(state, -a, 0), -m.velocity(state, a, 0))
            assert np.array_equal(m.velocity(state, np.zeros(2), 0), np.zeros(N))


@settings(max_examples=40, deadline=None)
@given(state=states, action=actions)
def test_scl_columns_are_orthonormal_and_speed_is_scale_times_input(trained, state, action):
    scl = trained["scl"].action_map
    basis = SCLMap.basis(nets.NUMPY, scl._params, (state - scl.normalisation.state_mean)[None])[0]  # (n, 2)
    np.testing.assert_allclose(basis.T @ basis, np.eye(2), atol=1e-12)
    speed = np.linalg.norm(scl.velocity(state, action, 0))
    assert speed == pytest.approx(scl.normalisation.speed_scale * np.linalg.norm(action), rel=1e-9, abs=1e-12)


# -- DPC ---------------------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(state=states)
def test_dpc_covariance_is_symmetric_positive_definite_above_the_noise_floor(trained, state):
    dpc = trained["dpc"].action_map
    x_n = (state - dpc.normalisation.state_mean)[None]
    cov = DPCMap.covariance(nets.NUMPY, dpc._params, x_n, dpc.config.sigma)[0]
    np.testing.assert_allclose(cov, cov.T, atol=1e-12)
    assert np.linalg.eigvalsh(cov).min() >= dpc.config.sigma**2 * (1 - 1e-6)


def test_dpc_modes_are_eigenvector_pairs_in_decreasing_eigenvalue_order(trained, demos):
    dpc = trained["dpc"].action_map.__class__.from_trained(
        "panda", dict(trained["dpc"].action_map.config_dict(), n_modes=3), trained["dpc"].action_map.export_weights(),
        trained["dpc"].action_map.normalisation,
    )
    q = demos.episodes[1].q[50]
    x_n = (q - dpc.normalisation.state_mean)[None]
    values, vectors = np.linalg.eigh(DPCMap.covariance(nets.NUMPY, dpc._params, x_n, dpc.config.sigma)[0])
    values, vectors = values[::-1], vectors[:, ::-1]
    for mode in range(3):
        dpc.reset()
        for axis in range(2):
            e = np.zeros(2)
            e[axis] = 1.0
            v = dpc.velocity(q, e, mode) / dpc.normalisation.speed_scale
            assert abs(abs(v @ vectors[:, 2 * mode + axis]) - 1.0) < 1e-9
    assert values[0] >= values[1] >= values[2]


def test_dpc_mode_count_is_configurable_and_checked():
    for k in (1, 2, 3):
        assert make_action_map("dpc", "panda", {"n_modes": k}).n_modes == k
    with pytest.raises(ConfigError) as info:
        make_action_map("dpc", "panda", {"n_modes": 4})
    assert str(info.value) == "invalid config for action map 'dpc': n_modes must be 1, 2 or 3, got 4"


def test_dpc_sign_guard_flips_a_reversed_eigenvector_back_and_reset_clears_it():
    dpc = make_action_map("dpc", "panda", {"n_modes": 1})
    rng = np.random.default_rng(0)
    first, _ = np.linalg.qr(rng.normal(size=(N, 2)))
    assert np.array_equal(dpc.apply_sign_guard(first), first)
    # The next tick's second eigenvector arrives with its sign flipped (cosine -1 < -0.95) ...
    flipped = first * np.array([1.0, -1.0])
    np.testing.assert_array_equal(dpc.apply_sign_guard(flipped), first)
    # ... but a genuine 90-degree turn (cosine 0) is left alone.
    turned = np.stack([first[:, 1], first[:, 0]], axis=1)
    np.testing.assert_array_equal(dpc.apply_sign_guard(turned), turned)
    dpc.reset()
    np.testing.assert_array_equal(dpc.apply_sign_guard(-turned), -turned)


def test_dpc_sign_guard_keeps_the_motion_continuous_across_a_canonical_sign_flip(monkeypatch):
    """An eigenvector turning through 90° from the reference flips its canonical sign; the guard
    keeps the commanded velocity continuous between ticks, and a reset shows the raw flip."""
    dpc = make_action_map("dpc", "panda", {"n_modes": 1})
    e0, e1 = np.eye(N)[0], np.eye(N)[1]

    def covariance(ops, params, x_n):
        angle = np.pi / 2 + x_n[0, 0]  # the top eigenvector is at `angle` from joint 1's axis
        top = np.cos(angle) * e0 + np.sin(angle) * e1
        return (np.outer(top, top) * 4.0 + np.eye(N) * 0.01)[None]

    monkeypatch.setattr(dpc, "_covariance", covariance)
    q = np.asarray(dpc.normalisation.state_mean).copy()
    before, after = q.copy(), q.copy()
    before[0] -= 0.01
    after[0] += 0.01
    dpc.reset()
    v_before = dpc.velocity(before, np.array([1.0, 0.0]), 0)
    v_after = dpc.velocity(after, np.array([1.0, 0.0]), 0)
    assert v_before @ v_after > 0.99 * np.linalg.norm(v_before) * np.linalg.norm(v_after)
    dpc.reset()
    raw_after = dpc.velocity(after, np.array([1.0, 0.0]), 0)
    assert v_before @ raw_after < -0.99 * np.linalg.norm(v_before) * np.linalg.norm(raw_after)


# -- CAE and AE (Loss) -------------------------------------------------------------------------------


def test_cae_drifts_at_zero_input_and_ae_loss_drifts_much_less(trained, demos):
    q = np.concatenate([demos.episodes[i].q for i in trained["cae"].val_episodes])[::20]

    def mean_drift(name):
        m = trained[name].action_map
        return float(np.mean([np.linalg.norm(m.velocity(x, np.zeros(2), 0)) for x in q]))

    def relative_oddness(name):
        m = trained[name].action_map
        a = np.array([0.6, -0.5])
        residual = [np.linalg.norm(m.velocity(x, a, 0) + m.velocity(x, -a, 0)) for x in q]
        size = [np.linalg.norm(m.velocity(x, a, 0)) for x in q]
        return float(np.sum(residual) / np.sum(size))

    cae_drift, ae_drift = mean_drift("cae"), mean_drift("ae_loss")
    assert cae_drift > 0.05  # rad/s: the baseline moves on its own, as in the thesis
    assert ae_drift < cae_drift / 5
    assert relative_oddness("ae_loss") < relative_oddness("cae") / 3
    assert trained["cae"].action_map.claims == frozenset()


# AE (Loss) is odd only approximately, so the search is derandomized: the same 30 states every run.
@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(index=st.integers(0, 10_000), offset=st.lists(st.floats(-0.1, 0.1), min_size=N, max_size=N), action=actions)
def test_near_demonstrated_states_cae_drifts_and_ae_loss_is_approximately_odd(trained, demos, index, offset, action):
    q = np.concatenate([e.q for e in demos.episodes])
    state = q[index % len(q)] + np.array(offset)
    cae, ae = trained["cae"].action_map, trained["ae_loss"].action_map
    assert np.linalg.norm(cae.velocity(state, np.zeros(2), 0)) > 0.01  # rad/s
    a = action / max(1.0, float(np.linalg.norm(action)))
    residual = np.linalg.norm(ae.velocity(state, a, 0) + ae.velocity(state, -a, 0))
    assert residual < 0.1 * ae.normalisation.speed_scale  # within 10% of full-stick speed


# -- Lipschitz projection ------------------------------------------------------------------------------


def test_spectral_projection_bounds_every_layer_of_the_run_time_network(demos):
    config = dict(ACTION_MAPS.get("scl").tiny_config, learning_rate=3e-2)
    bounded = train_action_map("scl", demos, config=dict(config, lipschitz=1.0), seeds=1, epochs=5)
    free = train_action_map("scl", demos, config=dict(config, lipschitz=None), seeds=1, epochs=5)
    norms = spectral_norms(bounded.action_map.export_weights())
    assert set(norms) == {"dec.0.weight", "dec.1.weight", "dec.2.weight"}
    assert max(norms.values()) <= 1.0 + 1e-6
    assert max(spectral_norms(free.action_map.export_weights()).values()) > 1.1


def test_spectral_projector_splits_the_network_bound_over_layers():
    import torch

    torch.manual_seed(0)
    weights = [torch.randn(20, 10) * 3, torch.randn(10, 20) * 3]
    projector = SpectralProjector(weights, layer_bound=0.5, seed=0)
    for _ in range(30):
        projector.step()  # power iteration converges to the top singular value
    norms = [float(torch.linalg.matrix_norm(w, ord=2)) for w in weights]
    assert max(norms) < 0.5 * 1.01
    projector.project_exact()
    assert max(float(torch.linalg.matrix_norm(w, ord=2)) for w in weights) <= 0.5 + 1e-6


# -- construction, backends, cost -----------------------------------------------------------------------


@pytest.mark.parametrize("name", LEARNED)
def test_untrained_maps_are_deterministic_and_marked_untrained(name):
    a, b = make_action_map(name, "panda"), make_action_map(name, "panda")
    assert a.trained is False
    q = np.linspace(-0.5, 0.5, N)
    np.testing.assert_array_equal(a.velocity(q, np.array([0.3, -0.2]), 0), b.velocity(q, np.array([0.3, -0.2]), 0))


@pytest.mark.parametrize("name", LEARNED)
def test_numpy_and_torch_backends_agree(trained, demos, name):
    numpy_map = trained[name].action_map
    torch_map = numpy_map.with_backend("torch")
    for q in demos.episodes[0].q[::60]:
        for a in (np.array([0.4, 0.1]), np.array([-0.9, 0.3])):
            numpy_map.reset()
            torch_map.reset()
            np.testing.assert_allclose(torch_map.velocity(q, a, 0), numpy_map.velocity(q, a, 0), rtol=1e-9, atol=1e-12)


def test_velocity_rejects_wrong_shapes_and_modes(trained):
    scl = trained["scl"].action_map
    with pytest.raises(Exception, match=r"state must have shape \(7,\), got \(6,\)"):
        scl.velocity(np.zeros(6), np.zeros(2), 0)
    with pytest.raises(Exception, match=r"mode must be in \[0, 1\), got 1"):
        scl.velocity(np.zeros(N), np.zeros(2), 1)


def test_default_size_maps_cost_well_under_the_tick():
    """Thesis-size networks (2 x 256) at batch 1 on the numpy backend; the tick is 10 ms."""
    q = np.linspace(-0.5, 0.5, N)
    a = np.array([0.3, 0.4])
    for name in ("scl", "dpc", "noah", "cae"):
        m = make_action_map(name, "panda")
        for _ in range(20):
            m.velocity(q, a, 0)
        times = []
        for _ in range(200):
            start = time.perf_counter()
            m.velocity(q, a, 0)
            times.append(time.perf_counter() - start)
        assert np.median(times) < 2e-3, (name, np.median(times))  # generous: shared, loaded CPUs
