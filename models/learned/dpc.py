"""DPC: deep principal components, eigenvector modes of a state-conditioned covariance (thesis §4.2).

A network maps the centred state to ``H(x)`` (n, r) and the covariance is

    Σ(x) = H(x) H(x)ᵀ + σ² I        (σ = 0.01, B.1.1; in normalised velocity units)

trained by the zero-mean Gaussian negative log-likelihood of eq. 3.2,

    mean_i [ ẋ_iᵀ Σ(x_i)⁻¹ ẋ_i + log det Σ(x_i) ],

(the thesis prints ``- log det``; the likelihood of a Gaussian has ``+ log det``, which is what is
minimised here, without the constant ``n log 2π`` and the factor 1/2). No encoder is needed.

At run time the eigenvectors of Σ(x) are sorted by decreasing eigenvalue and taken in pairs: mode m
is ``f(x, a, m) = speed_scale · [v_2m, v_2m+1] a`` — linear, exactly odd and drift-free, with
``‖f‖ = speed_scale · ‖a‖`` [rad/s]. ``n_modes`` is 1, 2 or 3 and may change at load time (the
network does not depend on it).

Eigenvector signs. ``eigh`` returns each eigenvector up to sign. Each is first made to point along
the matching global (uncentred PCA) direction of the training velocities, stored as
``ref.directions`` (so the map is a deterministic function of x). Where that choice still flips
between consecutive ticks — the "eigen flipping problem" — the sign guard of §4.2 flips the
eigenvector back when its cosine with the previous tick's eigenvector is below -0.95.
:meth:`reset` forgets the previous tick. Every call to :meth:`velocity` is a tick for the guard.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from models.base import register_action_map
from models.learned import nets
from models.learned._base import LearnedActionMap, LearnedMapConfig, mlp_width, weights_mismatch
from models.learned.fitting import FitOutcome
from models.learned.pca import principal_components
from server.kernel.errors import ConfigError


@dataclass(frozen=True)
class DPCConfig(LearnedMapConfig):
    """DPC hyper-parameters; defaults are the thesis's (B.1.1, §4.2).

    Attributes:
        hidden: Hidden widths of the H(x) network (tanh): 256, 256.
        rank: Columns r of H(x); None for r = n (full rank).
        sigma: σ of the σ²I floor on Σ(x), in normalised velocity units: 0.01.
        n_modes: 1, 2 or 3 modes of two eigenvectors each (3 in §4.2; 1 and 2 in the Barrier study).
        flip_cosine: The sign guard flips an eigenvector whose cosine with the previous tick's is
            below this: -0.95.
        epochs: 2000 (user studies, B.1.1). learning_rate: Adam 1e-4. batch_size: 256.
        lipschitz: L = 1.0 on the H(x) network (B.1.1).
    """

    hidden: tuple[int, ...] = (256, 256)
    rank: int | None = None
    sigma: float = 0.01
    n_modes: int = 3
    flip_cosine: float = -0.95
    epochs: int = 2000
    learning_rate: float = 1e-4
    lipschitz: float | None = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        self._check_sizes("hidden", self.hidden)
        if self.n_modes not in (1, 2, 3):
            raise ConfigError(f"n_modes must be 1, 2 or 3, got {self.n_modes!r}")
        if self.rank is not None and (not isinstance(self.rank, int) or self.rank < 1):
            raise ConfigError(f"rank must be None or an integer >= 1, got {self.rank!r}")
        if not (isinstance(self.sigma, (int, float)) and np.isfinite(self.sigma) and self.sigma > 0):
            raise ConfigError(f"sigma must be a finite number > 0, got {self.sigma!r}")
        if not -1.0 <= self.flip_cosine <= 0.0:
            raise ConfigError(f"flip_cosine must be in [-1, 0], got {self.flip_cosine!r}")


@register_action_map
class DPCMap(LearnedActionMap):
    """Deep principal components action map with the sign-flip guard; see the module docstring."""

    name = "dpc"
    config_class = DPCConfig
    tiny_config = {"hidden": [32, 32], "learning_rate": 3e-3, "n_modes": 1}
    claims = frozenset({"zero_drift", "odd", "linear"})
    runtime_fields: ClassVar[frozenset[str]] = frozenset({"n_modes", "flip_cosine"})
    runtime_prefixes = ("dec.", "ref.")

    def __init__(self, *args, **kwargs) -> None:
        self._previous: np.ndarray | None = None
        super().__init__(*args, **kwargs)

    @property
    def n_modes(self) -> int:
        return self.config.n_modes

    def mode_labels(self) -> list[str]:
        return [f"DPC {m + 1}" for m in range(self.n_modes)]

    def reset(self) -> None:
        """Forget the previous tick's eigenvectors (start of an episode)."""
        self._previous = None

    def _validate_runtime(self) -> None:
        if 2 * self.config.n_modes > self._state_dim:
            raise ConfigError(
                f"dpc with {self.config.n_modes} modes needs {2 * self.config.n_modes} eigenvectors, "
                f"but the arm has only {self._state_dim} joints"
            )

    @classmethod
    def required_keys(cls) -> tuple[str, ...]:
        return ("dec.0.weight", "ref.directions")

    @classmethod
    def check_params(cls, params, state_dim: int) -> None:
        super().check_params(params, state_dim)
        n_out = mlp_width(cls.name, params, "dec", state_dim, state_dim)
        if n_out % state_dim or params["ref.directions"].shape != (state_dim, state_dim):
            raise weights_mismatch(cls.name, params, state_dim)

    @classmethod
    def init_params(cls, state_dim: int, config: DPCConfig, rng) -> nets.Params:
        rank = config.rank or state_dim
        params: nets.Params = {}
        nets.init_mlp(rng, params, "dec", (state_dim, *config.hidden, state_dim * rank))
        params["ref.directions"] = np.eye(state_dim)
        return params

    @classmethod
    def constrained_keys(cls, params) -> list[str]:
        return sorted(k for k in params if k.startswith("dec.") and k.endswith(".weight"))

    # -- the covariance and its modes -------------------------------------------------------------

    @classmethod
    def covariance(cls, ops, params, x_n, sigma: float):
        """Σ(x) = H Hᵀ + σ² I, shape (B, n, n), for centred states (B, n)."""
        h = nets.mlp(ops, params, "dec", x_n)
        n = x_n.shape[-1]
        h = h.reshape(h.shape[0], n, -1)
        return h @ ops.transpose(h) + (sigma * sigma) * ops.eye_like(n, h)

    def _covariance(self, ops, params, x_n):
        return self.covariance(ops, params, x_n, self.config.sigma)

    def eigenvectors(self, ops, params, x_n) -> tuple[np.ndarray, np.ndarray]:
        """Eigenvalues (n,) and sign-canonical eigenvectors (n, n) of Σ at one state, decreasing."""
        values, vectors = ops.eigh(self._covariance(ops, params, x_n)[0])
        if not isinstance(values, np.ndarray):
            values, vectors = values.numpy(), vectors.numpy()
        values, vectors = values[::-1].copy(), vectors[:, ::-1].copy()
        reference = np.asarray(self._params["ref.directions"])
        alignment = np.sum(vectors * reference, axis=0)
        largest = vectors[np.argmax(np.abs(vectors), axis=0), np.arange(vectors.shape[1])]
        sign = np.where(np.abs(alignment) > 1e-6, np.sign(alignment), np.sign(largest))
        return values, vectors * np.where(sign == 0, 1.0, sign)

    def apply_sign_guard(self, vectors: np.ndarray) -> np.ndarray:
        """Flip columns whose cosine with the previous tick's is below ``flip_cosine``; remember them."""
        vectors = np.array(vectors, dtype=np.float64)
        if self._previous is not None and self._previous.shape == vectors.shape:
            cosine = np.sum(vectors * self._previous, axis=0)
            vectors[:, cosine < self.config.flip_cosine] *= -1.0
        self._previous = vectors.copy()
        return vectors

    def decode(self, ops, params, x_n, a_n, mode: int):
        _, vectors = self.eigenvectors(ops, params, x_n)
        guarded = self.apply_sign_guard(vectors[:, : 2 * self.n_modes])
        a = np.asarray(a_n, dtype=np.float64)
        return a @ guarded[:, 2 * mode : 2 * mode + 2].T

    # -- training ---------------------------------------------------------------------------------

    @classmethod
    def training_loss(cls, ops, params, x_n, xdot_n, config: DPCConfig):
        """Mean of ẋᵀ Σ⁻¹ ẋ + log det Σ over the batch (eq. 3.2 up to constants)."""
        torch = ops.torch
        cov = cls.covariance(ops, params, x_n, config.sigma)
        chol = torch.linalg.cholesky(cov)
        z = torch.linalg.solve_triangular(chol, xdot_n.unsqueeze(-1), upper=False)
        quadratic = (z * z).sum(dim=(-1, -2))
        logdet = 2.0 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
        return (quadratic + logdet).mean()

    @classmethod
    def fit(cls, **options) -> FitOutcome:
        """:meth:`LearnedActionMap.fit`, then the training velocities' principal directions as
        the sign guard's reference."""
        outcome = super().fit(**options)
        outcome.params["ref.directions"] = principal_components(options["xdot_train"])[0]
        return outcome
