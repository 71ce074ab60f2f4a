"""NOAH: the nonlinear odd action hypernetwork (thesis §3.2.1, Fig. 3.2).

A hypernetwork turns the centred state into features ``φ(x)`` (an MLP with tanh, 48 units) and
predicts every layer of a bias-free subnetwork that acts on the action:

    W^i(x) = H^i ⊗ φ(x) + B^i          (H^i: (h_out · h_in, w), B^i: (h_out · h_in,))
    h^i = tanh(W^i(x) h^(i-1)),  h^0 = latent_scale · a
    ẋ_n = W^k(x) h^(k-1)

``B^i`` biases the *predicted weights*, not the subnetwork's outputs, and tanh is odd, so
``f(x, -a) = -f(x, a)`` and ``f(x, 0) = 0`` hold exactly, in floating point too (negation commutes
with every product, sum and tanh). NOAH is monotone in the input scale in the sense of Theorem 3
only approximately: saturating units can be combined with opposite signs, so ``teleop-study
verify`` measures it rather than assuming it.

Trained as an autoencoder on reconstruction MSE (the encoder generates the actions, Fig. 3.2).
Parameters: ``dec.phi.i`` (state features), ``dec.h.i`` (H^i as weight, B^i as bias), ``enc.i``.
The defaults (32 subnetwork units, 48 hypernetwork units, three subnetwork layers) give about
65,000 decoder parameters for a 7-joint arm, as in §4.1.3.
"""

from __future__ import annotations

from dataclasses import dataclass

from models.base import register_action_map
from models.learned import nets
from models.learned._base import LearnedMapConfig, mlp_width, weights_mismatch
from models.learned.scl import EncodedMap, init_encoder


@dataclass(frozen=True)
class NOAHConfig(LearnedMapConfig):
    """NOAH hyper-parameters; defaults are the thesis's (§4.1.3).

    Attributes:
        hyper_hidden: Widths of the state-feature network φ(x) (tanh): one layer of 48.
        sub_hidden: Hidden widths of the bias-free subnetwork (tanh): 32, 32 (three linear layers).
        encoder_hidden: Hidden widths of the training-only encoder: 256, 256.
        epochs: 500 (the user-study setting of §4.1.3; 1000 for the offline experiments).
        learning_rate: Adam, 1e-3. batch_size: 256.
        lipschitz: None (§4.1.3 reports no bound); a float bounds every φ and H^i layer.
    """

    hyper_hidden: tuple[int, ...] = (48,)
    sub_hidden: tuple[int, ...] = (32, 32)
    encoder_hidden: tuple[int, ...] = (256, 256)
    # epochs, learning_rate, batch_size and lipschitz: LearnedMapConfig's defaults.

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check_sizes("hyper_hidden", self.hyper_hidden)
        self._check_sizes("sub_hidden", self.sub_hidden, allow_empty=True)
        self._check_sizes("encoder_hidden", self.encoder_hidden)


def subnetwork_layers(params: nets.Params) -> list[tuple[int, int]]:
    """(h_in, h_out) of each subnetwork layer, from the H^i shapes; the first input is the action."""
    dims, h_in, i = [], 2, 0
    while f"dec.h.{i}.weight" in params:
        h_out = params[f"dec.h.{i}.weight"].shape[0] // h_in
        dims.append((h_in, h_out))
        h_in, i = h_out, i + 1
    return dims


def noah_forward(ops, params: nets.Params, x_n, a_n):
    """Normalised velocities (B, n) for centred states (B, n) and scaled actions (B, 2)."""
    phi = nets.mlp(ops, params, "dec.phi", x_n, final_activation=True)  # (B, w)
    layers = subnetwork_layers(params)
    h = a_n
    for i, (h_in, h_out) in enumerate(layers):
        weights = nets.linear(params, f"dec.h.{i}", phi).reshape(phi.shape[0], h_out, h_in)
        h = ops.einsum("boi,bi->bo", weights, h)
        if i < len(layers) - 1:
            h = ops.tanh(h)
    return h


@register_action_map
class NOAHMap(EncodedMap):
    """Nonlinear odd action hypernetwork; see the module docstring."""

    name = "noah"
    config_class = NOAHConfig
    tiny_config = {"hyper_hidden": [16], "sub_hidden": [16, 16], "encoder_hidden": [32, 32], "learning_rate": 3e-3}
    claims = frozenset({"zero_drift", "odd"})
    uses_latent = True

    @classmethod
    def required_keys(cls) -> tuple[str, ...]:
        return ("dec.phi.0.weight", "dec.h.0.weight")

    @classmethod
    def check_params(cls, params, state_dim: int) -> None:
        super().check_params(params, state_dim)
        width = mlp_width(cls.name, params, "dec.phi", state_dim, state_dim)
        layers = subnetwork_layers(params)
        for i, (h_in, h_out) in enumerate(layers):
            if params[f"dec.h.{i}.weight"].shape != (h_in * h_out, width):
                raise weights_mismatch(cls.name, params, state_dim)
        if layers[-1][1] != state_dim:
            raise weights_mismatch(cls.name, params, state_dim)

    @classmethod
    def init_params(cls, state_dim: int, config: NOAHConfig, rng) -> nets.Params:
        params: nets.Params = {}
        nets.init_mlp(rng, params, "dec.phi", (state_dim, *config.hyper_hidden))
        width = config.hyper_hidden[-1]
        sizes = (2, *config.sub_hidden, state_dim)
        for i, (h_in, h_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            # H^i maps φ (w) to the h_out x h_in weights; its bias is the hypernetwork bias B^i.
            nets.init_linear(rng, params, f"dec.h.{i}", width, h_in * h_out)
        init_encoder(rng, params, state_dim, config.encoder_hidden)
        return params

    @classmethod
    def reconstruct(cls, ops, params, x_n, latent):
        return noah_forward(ops, params, x_n, latent)
