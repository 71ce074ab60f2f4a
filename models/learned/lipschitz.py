"""Lipschitz bound by spectral-norm projection (Gouk et al., 2021, Algorithm 2; thesis §3.3.2, B.1.1).

After every optimiser step each constrained weight matrix is projected back into the ball of spectral
norm ``λ``::

    W <- W / max(1, ‖W‖₂ / λ)

tanh is 1-Lipschitz, so an MLP whose k constrained layers each satisfy ``‖W‖₂ <= λ`` is Lipschitz
with constant ``<= λ^k`` in its input. A network bound ``L`` is therefore split evenly,
``λ = L^(1/k)`` (for the thesis's ``L = 1.0`` every layer gets ``λ = 1``).

During training ``‖W‖₂`` is estimated by one power iteration per step with persistent vectors (as
Gouk et al. do); the estimate approaches the norm from below, so :func:`project_exact` finishes
training with an exact SVD-based projection and the bound then holds exactly.

The bound is on the network in its own input units (states centred but in [rad], velocities divided
by the map's speed scale); see each map's docstring for what it implies for the map in [rad/s].
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


class SpectralProjector:
    """Projects a set of torch weight tensors to spectral norm <= ``layer_bound`` after each step.

    Args:
        weights: The constrained weight tensors, each of shape (out, in) (a leaf with requires_grad).
        layer_bound: λ, the per-layer spectral-norm bound.
        seed: Seed of the power-iteration start vectors.
    """

    def __init__(self, weights: Iterable, layer_bound: float, *, seed: int) -> None:
        import torch

        self.torch = torch
        self.weights = list(weights)
        self.layer_bound = float(layer_bound)
        generator = torch.Generator().manual_seed(int(seed))
        self._u = []
        for w in self.weights:
            u = torch.randn(w.shape[0], generator=generator, dtype=w.dtype)
            self._u.append(u / u.norm())

    def step(self) -> None:
        """One power iteration per weight and, where the estimate exceeds λ, a projection."""
        torch = self.torch
        with torch.no_grad():
            for i, w in enumerate(self.weights):
                v = w.T @ self._u[i]
                v = v / v.norm().clamp_min(1e-12)
                u = w @ v
                sigma = u.norm()
                self._u[i] = u / sigma.clamp_min(1e-12)
                if sigma > self.layer_bound:
                    w.mul_(self.layer_bound / sigma)

    def project_exact(self) -> None:
        """Exact projection (largest singular value by SVD) of every weight."""
        torch = self.torch
        with torch.no_grad():
            for w in self.weights:
                sigma = torch.linalg.matrix_norm(w, ord=2)
                if sigma > self.layer_bound:
                    w.mul_(self.layer_bound / sigma)


def layer_bound_for(network_bound: float, n_layers: int) -> float:
    """Per-layer λ such that ``λ ** n_layers == network_bound``."""
    if n_layers < 1:
        raise ValueError("a Lipschitz bound needs at least one constrained layer")
    return float(network_bound) ** (1.0 / n_layers)


def spectral_norms(weights: dict[str, np.ndarray]) -> dict[str, float]:
    """Exact spectral norm of every weight matrix (keys ending in ``.weight``), for reports."""
    return {
        key: float(np.linalg.norm(np.asarray(value, dtype=np.float64), ord=2))
        for key, value in weights.items()
        if key.endswith(".weight") and np.ndim(value) == 2
    }
