"""PCA: global principal components of the demonstrated velocities, not mean-centred (thesis §4.1).

The components are the right singular vectors of the raw (uncentred) velocity matrix
``Q̇ (N, n) = U S Vᵀ`` — equivalently the eigenvectors of the second-moment matrix ``Q̇ᵀQ̇ / N``,
eigenvalues ``S² / N``. No mean is subtracted: a mean would act as a bias and the map would drift
at zero input. Mode ``m`` drives components ``2m`` and ``2m + 1`` (in decreasing eigenvalue order):

    f(x, a, m) = speed_scale · [v_2m, v_2m+1] a

so ``‖f‖ = speed_scale · ‖a‖`` [rad/s]. Each component's sign is fixed so that its largest-magnitude
entry is positive. The map ignores the state; it is linear, odd and drift-free.

Weights: ``components`` (n, n), columns in decreasing eigenvalue order, and ``eigenvalues`` (n,) in
normalised units (velocities divided by ``speed_scale``). All n components are kept, so ``n_modes``
can change at load time without refitting.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from models.base import register_action_map
from models.learned import nets
from models.learned._base import LearnedActionMap, LearnedMapConfig
from models.learned.fitting import FitOutcome, timed
from server.kernel.errors import ConfigError


@dataclass(frozen=True)
class PCAConfig(LearnedMapConfig):
    """PCA has no training hyper-parameters beyond the shared ones, which it ignores.

    Attributes:
        n_modes: Mode count; mode m uses components 2m, 2m+1. The thesis uses 1 (§4.1.1, two
            components) and 3 (§4.2, "DPC and PCA had three modes"). Changeable at load time.
    """

    n_modes: int = 3
    epochs: int = 1

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.n_modes, int) or self.n_modes < 1:
            raise ConfigError(f"n_modes must be an integer >= 1, got {self.n_modes!r}")


def principal_components(velocities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Uncentred principal components of ``velocities`` (N, n).

    Returns:
        components: (n, n), column j is the j-th component (decreasing eigenvalue), sign-fixed.
        eigenvalues: (n,), ``S² / N`` of the uncentred velocities, decreasing.
    """
    v = np.asarray(velocities, dtype=np.float64)
    count, n = v.shape
    if count >= n:
        _, s, vt = np.linalg.svd(v, full_matrices=False)  # vt (n, n); U is never formed
        components, eigenvalues = vt.T.copy(), s**2 / count
    else:  # fewer tuples than joints: complete the basis from the (rank-deficient) second moment
        eigenvalues, components = np.linalg.eigh(v.T @ v / max(count, 1))
        eigenvalues, components = np.clip(eigenvalues[::-1], 0.0, None), components[:, ::-1].copy()
    for j in range(n):
        if components[np.argmax(np.abs(components[:, j])), j] < 0:
            components[:, j] *= -1
    return components, eigenvalues


def best_mode_residual(components: np.ndarray, n_modes: int, xdot: np.ndarray) -> np.ndarray:
    """Per tuple, the smallest squared residual of projecting ``xdot`` (N, n) onto one mode's span."""
    residuals = []
    for m in range(n_modes):
        basis = components[:, 2 * m : 2 * m + 2]
        projected = xdot @ basis @ basis.T
        residuals.append(np.sum((xdot - projected) ** 2, axis=1))
    return np.min(np.stack(residuals), axis=0)


@register_action_map
class PCAMap(LearnedActionMap):
    """Global, uncentred PCA action map; see the module docstring."""

    name = "pca"
    config_class = PCAConfig
    tiny_config = {"n_modes": 1}
    claims = frozenset({"zero_drift", "odd", "linear"})
    runtime_fields: ClassVar[frozenset[str]] = frozenset({"n_modes"})
    runtime_prefixes = ("components", "eigenvalues")
    closed_form = True

    @property
    def n_modes(self) -> int:
        return self.config.n_modes

    def mode_labels(self) -> list[str]:
        return [f"PC {2 * m + 1}-{2 * m + 2}" for m in range(self.n_modes)]

    def _validate_runtime(self) -> None:
        if 2 * self.config.n_modes > self._state_dim:
            raise ConfigError(
                f"pca with {self.config.n_modes} modes needs {2 * self.config.n_modes} components, "
                f"but the arm has only {self._state_dim} joints"
            )

    @classmethod
    def required_keys(cls) -> tuple[str, ...]:
        return ("components", "eigenvalues")

    @classmethod
    def check_params(cls, params, state_dim: int) -> None:
        super().check_params(params, state_dim)
        if params["components"].shape != (state_dim, state_dim):
            raise ConfigError(
                f"pca components have shape {params['components'].shape}, expected ({state_dim}, {state_dim})"
            )

    @classmethod
    def init_params(cls, state_dim: int, config, rng: np.random.Generator) -> nets.Params:
        """Untrained PCA: the joint axes in order (mode m drives joints 2m and 2m+1)."""
        return {"components": np.eye(state_dim), "eigenvalues": np.ones(state_dim)}

    def decode(self, ops, params, x_n, a_n, mode: int):
        basis = params["components"][:, 2 * mode : 2 * mode + 2]  # (n, 2)
        return a_n @ ops.transpose(basis)

    @classmethod
    def fit(cls, *, state_dim, config, x_train, xdot_train, x_val, xdot_val, seed, progress=None) -> FitOutcome:
        """Closed form; ``seed`` is irrelevant. Losses: mean best-single-mode squared residual."""
        stopwatch = timed()
        components, eigenvalues = principal_components(xdot_train)
        n_modes = min(config.n_modes, state_dim // 2)
        train_loss = float(np.mean(best_mode_residual(components, n_modes, xdot_train)))
        val_loss = None
        if x_val is not None and len(x_val):
            val_loss = float(np.mean(best_mode_residual(components, n_modes, xdot_val)))
        if progress is not None:
            progress(0, train_loss)
        params = {"components": components, "eigenvalues": eigenvalues}
        return FitOutcome(params, train_loss, val_loss, [(0, train_loss)], stopwatch())
