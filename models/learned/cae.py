"""CAE: the conditional autoencoder baseline of Losey et al. (thesis §2.3, §4.1.1).

Encoder ``g(x, ẋ) -> z`` (z in R², the joystick's dimension) and decoder ``f(x, z) -> ẋ``, both MLPs
with biases and tanh hidden layers, trained on the reconstruction MSE ``‖ẋ_n - f(x, g(x, ẋ_n))‖²``.
At run time the joystick replaces the latent: ``q̇ = speed_scale · f(x_n, latent_scale · a)``.

The decoder is affine inside, so ``f(x, 0) ≠ 0``: the arm drifts when the stick is released, and
``f(x, -a) ≠ -f(x, a)``. That is the behaviour the thesis measured (§4.1.1: "non-zero motion when no
input was provided"), so the map claims neither property; ``teleop-study verify`` reports its drift
without failing it.

Parameters: ``dec.i`` (decoder on the concatenated (x_n, z)) and ``enc.i`` (dropped from checkpoints).
"""

from __future__ import annotations

from dataclasses import dataclass

from models.base import register_action_map
from models.learned import nets
from models.learned._base import check_mlp
from models.learned.scl import EncodedConfig, EncodedMap, init_encoder


@dataclass(frozen=True)
class CAEConfig(EncodedConfig):
    """CAE hyper-parameters.

    Attributes:
        hidden: Decoder hidden widths (tanh): 256, 256 (§4.1.1).
        encoder_hidden: Encoder hidden widths (tanh): 256, 256 (§4.1.1).
        epochs: 500; learning_rate: Adam 1e-3; batch_size: 256. The thesis gives no training
            schedule for the CAE itself; these are §4.1.3's for AE (Loss), which is this CAE plus a
            regulariser, so the two baselines differ only in the loss.
        lipschitz: None (Losey et al. use no bound).
    """

    # Every default is EncodedConfig's and LearnedMapConfig's.


def decode(ops, params: nets.Params, x_n, z):
    """Decoder f(x, z): normalised velocities (B, n) for centred states (B, n) and latents (B, 2)."""
    return nets.mlp(ops, params, "dec", ops.concat([x_n, z], axis=-1))


@register_action_map
class CAEMap(EncodedMap):
    """Conditional autoencoder action map (drifts at zero input by design); see the module docstring."""

    name = "cae"
    config_class = CAEConfig
    claims = frozenset()
    uses_latent = True

    @classmethod
    def check_params(cls, params, state_dim: int) -> None:
        super().check_params(params, state_dim)
        check_mlp(cls.name, params, "dec", state_dim + 2, state_dim, state_dim)

    @classmethod
    def init_params(cls, state_dim: int, config: CAEConfig, rng) -> nets.Params:
        params: nets.Params = {}
        nets.init_mlp(rng, params, "dec", (state_dim + 2, *config.hidden, state_dim))
        init_encoder(rng, params, state_dim, config.encoder_hidden)
        return params

    @classmethod
    def reconstruct(cls, ops, params, x_n, latent):
        return decode(ops, params, x_n, latent)
