"""AE (Loss): the CAE trained with the odd-function regulariser (thesis §3.2.2, §4.1.3).

Same encoder and decoder as :mod:`models.learned.cae`; the loss per tuple adds the regulariser

    ‖(-ẋ) - f(x, -a)‖² + ‖f(x, g(x, 0))‖² + ‖g(x, 0)‖²,      a = g(x, ẋ),

which is the thesis's batch augmentation written out: every mini-batch also holds the negated tuple
``(x, -ẋ)`` decoded from ``-a`` and the zero tuple ``(x, 0)`` pushed through the encoder and decoder.
``odd_weight`` multiplies the regulariser (1 in the thesis).

The result is only approximately odd and drift-free — the architecture still has biases — so the map
claims neither property; ``teleop-study verify`` reports how close it gets (and the Corollary 7.1
reversibility bound that applies to approximately odd maps).
"""

from __future__ import annotations

from dataclasses import dataclass

from models.base import register_action_map
from models.learned.cae import CAEConfig, CAEMap, decode
from models.learned.scl import encode, squared_error
from server.kernel.errors import ConfigError


@dataclass(frozen=True)
class AELossConfig(CAEConfig):
    """AE (Loss) hyper-parameters: the CAE's (256-unit layers, Adam 1e-3, batch 256, 500 epochs,
    §4.1.3) plus the regulariser weight.

    Attributes:
        odd_weight: Weight of the odd-function regulariser relative to the reconstruction term: 1.
    """

    odd_weight: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (isinstance(self.odd_weight, (int, float)) and self.odd_weight >= 0):
            raise ConfigError(f"odd_weight must be a number >= 0, got {self.odd_weight!r}")


@register_action_map
class AELossMap(CAEMap):
    """CAE trained with the odd-function regulariser; see the module docstring."""

    name = "ae_loss"
    config_class = AELossConfig
    claims = frozenset()

    @classmethod
    def training_loss(cls, ops, params, x_n, xdot_n, config: AELossConfig):
        latent = encode(ops, params, x_n, xdot_n)
        reconstruction = squared_error(ops, decode(ops, params, x_n, latent), xdot_n)
        negated = squared_error(ops, decode(ops, params, x_n, -latent), -xdot_n)
        zero_latent = encode(ops, params, x_n, ops.zeros_like(xdot_n))
        zero_output = decode(ops, params, x_n, zero_latent)
        drift = (zero_output * zero_output).sum(-1).mean()
        latent_norm = (zero_latent * zero_latent).sum(-1).mean()
        return reconstruction + config.odd_weight * (negated + drift + latent_norm)
