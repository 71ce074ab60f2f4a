"""SCL: the state-conditioned linear map ``ẋ = W(x) a`` (thesis §3.2.1, §4.1; Przystupa et al.).

A network maps the centred state to a matrix ``W̃(x)`` (n, 2); Gram-Schmidt orthonormalises its two
columns into ``W(x)``, so at every state the stick moves the arm along two orthogonal joint-space
directions at ``‖f‖ = speed_scale · ‖a‖`` [rad/s]. The map is linear in ``a`` — exactly odd and
drift-free — and has one mode.

Training is an autoencoder on reconstruction error (§4.1, "optimizing only the reconstruction
error"): an encoder ``g(x, ẋ) -> a`` (an MLP with biases, used only in training) and the decoder
``W(x) a``; the loss is the mean squared error ``‖ẋ_n - W(x) g(x, ẋ_n)‖²`` per tuple in normalised
units.

Parameters: ``dec.i`` (the W̃ network, tanh hidden layers, output n·2 reshaped row-major to (n, 2))
and ``enc.i`` (the encoder, dropped from checkpoints).
"""

from __future__ import annotations

from dataclasses import dataclass

from models.base import register_action_map
from models.learned import nets
from models.learned._base import LearnedActionMap, LearnedMapConfig, check_mlp


@dataclass(frozen=True)
class EncodedConfig(LearnedMapConfig):
    """Widths of a decoder and of its training-only encoder (tanh): 256, 256 each by default."""

    hidden: tuple[int, ...] = (256, 256)
    encoder_hidden: tuple[int, ...] = (256, 256)

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check_sizes("hidden", self.hidden)
        self._check_sizes("encoder_hidden", self.encoder_hidden)


@dataclass(frozen=True)
class SCLConfig(EncodedConfig):
    """SCL hyper-parameters; defaults are the thesis's (B.1.1, same as DPC; §4.1.1 widths).

    Attributes:
        hidden: Hidden widths of the W(x) network (tanh): two layers of 256 (§4.1.1, B.1.1).
        encoder_hidden: Hidden widths of the training-only encoder: 256, 256 (B.1.1, "all decoders,
            and encoders where relevant").
        epochs: 2000 (B.1.1; §4.1.3 used 500-1000 at learning rate 1e-3).
        learning_rate: Adam, 1e-4 (B.1.1).
        batch_size: 256.
        lipschitz: L = 1.0 on the W(x) network by spectral-norm projection (B.1.1).
    """

    epochs: int = 2000
    learning_rate: float = 1e-4
    lipschitz: float | None = 1.0


def init_encoder(rng, params: nets.Params, state_dim: int, hidden: tuple[int, ...], latent_dim: int = 2) -> None:
    """Encoder ``g(x, ẋ) -> a``: an MLP with biases on the concatenated (x_n, ẋ_n)."""
    nets.init_mlp(rng, params, "enc", (2 * state_dim, *hidden, latent_dim))


def encode(ops, params: nets.Params, x_n, xdot_n):
    return nets.mlp(ops, params, "enc", ops.concat([x_n, xdot_n], axis=-1))


def squared_error(ops, prediction, target):
    """Mean over the batch of the per-tuple squared error ‖prediction - target‖²."""
    diff = prediction - target
    return (diff * diff).sum(-1).mean()


#: A small network and fast schedule for the training and checkpoint tests of the encoded maps.
TINY_ENCODED = {"hidden": [32, 32], "encoder_hidden": [32, 32], "learning_rate": 3e-3}


class EncodedMap(LearnedActionMap):
    """A map whose decoder is trained as an autoencoder with this module's training-only encoder.

    Subclasses give :meth:`reconstruct`, the decoder: normalised velocities (B, n) for centred
    states ``x_n`` (B, n) and latents (B, 2). It is the map at run time (the latent is the user's
    input) and, on the encoder's latents, the training reconstruction scored by :func:`squared_error`.
    """

    tiny_config = TINY_ENCODED

    @classmethod
    def required_keys(cls) -> tuple[str, ...]:
        return ("dec.0.weight",)

    @classmethod
    def reconstruct(cls, ops, params: nets.Params, x_n, latent):
        raise NotImplementedError

    def decode(self, ops, params, x_n, a_n, mode: int):
        return self.reconstruct(ops, params, x_n, a_n)

    @classmethod
    def encode(cls, ops, params, x_n, xdot_n):
        return encode(ops, params, x_n, xdot_n)

    @classmethod
    def training_loss(cls, ops, params, x_n, xdot_n, config):
        return squared_error(ops, cls.reconstruct(ops, params, x_n, encode(ops, params, x_n, xdot_n)), xdot_n)


@register_action_map
class SCLMap(EncodedMap):
    """State-conditioned linear action map; see the module docstring."""

    name = "scl"
    config_class = SCLConfig
    claims = frozenset({"zero_drift", "odd", "linear"})

    @classmethod
    def check_params(cls, params, state_dim: int) -> None:
        super().check_params(params, state_dim)
        check_mlp(cls.name, params, "dec", state_dim, 2 * state_dim, state_dim)

    @classmethod
    def init_params(cls, state_dim: int, config: SCLConfig, rng) -> nets.Params:
        params: nets.Params = {}
        nets.init_mlp(rng, params, "dec", (state_dim, *config.hidden, 2 * state_dim))
        init_encoder(rng, params, state_dim, config.encoder_hidden)
        return params

    @staticmethod
    def basis(ops, params: nets.Params, x_n):
        """Orthonormal W(x), shape (B, n, 2), for centred states (B, n)."""
        raw = nets.mlp(ops, params, "dec", x_n)
        return nets.gram_schmidt(ops, raw.reshape(raw.shape[0], -1, 2))

    @classmethod
    def reconstruct(cls, ops, params, x_n, latent):
        return ops.einsum("bij,bj->bi", cls.basis(ops, params, x_n), latent)

