"""Functional networks shared by every learned map, written once for numpy and for torch.

Each map's forward pass is a plain function of a parameter dict (``{"dec.0.weight": (out, in), ...}``)
and an array namespace (:data:`NUMPY` or :func:`torch_ops`). The same function therefore serves
training (torch float32 tensors with autograd), the torch run-time backend (float64 tensors under
``torch.inference_mode``) and the numpy run-time backend (float64 arrays), so the map a participant
drives is by construction the network that was trained.

Layouts follow ``torch.nn.Linear``: a layer ``name`` has ``name.weight`` of shape (out, in) and, unless
bias-free, ``name.bias`` of shape (out,). Inputs are batch-first, shape (B, features).

Initialisation follows the thesis (§2.2.2): every weight and bias is drawn from
``U(-sqrt(1/h_in), sqrt(1/h_in))`` where ``h_in`` is the layer's fan-in, from an explicit numpy seed.
torch is imported lazily, so building or running a numpy map never imports it.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np

Params = dict[str, Any]  # name -> np.ndarray or torch.Tensor


class NumpyOps:
    """The handful of array operations the forward passes need, for numpy arrays."""

    name = "numpy"

    @staticmethod
    def tanh(x):
        return np.tanh(x)

    @staticmethod
    def sqrt(x):
        return np.sqrt(x)

    @staticmethod
    def clamp_min(x, value: float):
        return np.maximum(x, value)

    @staticmethod
    def sum_keep(x, axis: int):
        return np.sum(x, axis=axis, keepdims=True)

    @staticmethod
    def transpose(x):
        """Swap the last two axes."""
        return np.swapaxes(x, -1, -2)

    @staticmethod
    def concat(xs, axis: int):
        return np.concatenate(xs, axis=axis)

    @staticmethod
    def stack(xs, axis: int):
        return np.stack(xs, axis=axis)

    @staticmethod
    def eye_like(n: int, like):
        return np.eye(n, dtype=like.dtype)

    @staticmethod
    def einsum(spec: str, *operands):
        return np.einsum(spec, *operands)

    @staticmethod
    def eigh(x):
        return np.linalg.eigh(x)

    @staticmethod
    def zeros_like(x):
        return np.zeros_like(x)


class TorchOps:
    """The same operations for torch tensors."""

    name = "torch"

    def __init__(self) -> None:
        import torch

        self.torch = torch

    def tanh(self, x):
        return self.torch.tanh(x)

    def sqrt(self, x):
        return self.torch.sqrt(x)

    def clamp_min(self, x, value: float):
        return self.torch.clamp_min(x, value)

    def sum_keep(self, x, axis: int):
        return self.torch.sum(x, dim=axis, keepdim=True)

    def transpose(self, x):
        return x.transpose(-1, -2)

    def concat(self, xs, axis: int):
        return self.torch.cat(list(xs), dim=axis)

    def stack(self, xs, axis: int):
        return self.torch.stack(list(xs), dim=axis)

    def eye_like(self, n: int, like):
        return self.torch.eye(n, dtype=like.dtype, device=like.device)

    def einsum(self, spec: str, *operands):
        return self.torch.einsum(spec, *operands)

    def eigh(self, x):
        return self.torch.linalg.eigh(x)

    def zeros_like(self, x):
        return self.torch.zeros_like(x)


NUMPY = NumpyOps()


@lru_cache(maxsize=1)
def torch_ops() -> TorchOps:
    """The torch namespace (imports torch on first use)."""
    return TorchOps()


# --------------------------------------------------------------------------------------------------
# Initialisation


def init_linear(
    rng: np.random.Generator, params: Params, name: str, n_in: int, n_out: int, *, bias: bool = True
) -> None:
    """Add layer ``name`` (weight (n_out, n_in), optional bias (n_out,)) to ``params``, float32."""
    bound = 1.0 / np.sqrt(n_in)
    params[f"{name}.weight"] = rng.uniform(-bound, bound, size=(n_out, n_in)).astype(np.float32)
    if bias:
        params[f"{name}.bias"] = rng.uniform(-bound, bound, size=(n_out,)).astype(np.float32)


def init_mlp(
    rng: np.random.Generator, params: Params, prefix: str, sizes: Sequence[int], *, bias: bool = True
) -> None:
    """Add an MLP ``sizes[0] -> sizes[1] -> ... -> sizes[-1]`` as layers ``prefix.0``, ``prefix.1``, ..."""
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        init_linear(rng, params, f"{prefix}.{i}", n_in, n_out, bias=bias)


def mlp_depth(params: Params, prefix: str) -> int:
    """Number of linear layers ``prefix.0 .. prefix.(k-1)`` present in ``params``."""
    depth = 0
    while f"{prefix}.{depth}.weight" in params:
        depth += 1
    return depth


# --------------------------------------------------------------------------------------------------
# Forward passes


def linear(params: Params, name: str, x):
    """``x @ W.T + b`` for a batch ``x`` of shape (B, in); the bias is skipped when absent."""
    y = x @ params[f"{name}.weight"].T
    bias = params.get(f"{name}.bias")
    return y if bias is None else y + bias


def mlp(ops, params: Params, prefix: str, x, *, final_activation: bool = False):
    """An MLP with tanh hidden activations (and a linear output unless ``final_activation``)."""
    depth = mlp_depth(params, prefix)
    for i in range(depth):
        x = linear(params, f"{prefix}.{i}", x)
        if i < depth - 1 or final_activation:
            x = ops.tanh(x)
    return x


def gram_schmidt(ops, w, *, eps: float = 1e-12):
    """Orthonormalise the columns of a batch of matrices by (classical) Gram-Schmidt.

    Args:
        w: Matrices, shape (B, n, k), k <= n; columns are processed left to right.
        eps: Floor on a column's norm, so a vanishing column cannot divide by zero.

    Returns:
        Shape (B, n, k); column j is the normalised part of ``w[:, :, j]`` orthogonal to columns < j.
    """
    columns = []
    for j in range(w.shape[-1]):
        v = w[..., j : j + 1]  # (B, n, 1)
        for q in columns:
            v = v - ops.sum_keep(q * v, axis=-2) * q
        norm = ops.sqrt(ops.clamp_min(ops.sum_keep(v * v, axis=-2), eps * eps))
        columns.append(v / norm)
    return ops.concat(columns, axis=-1)


def to_numpy64(params: Params) -> dict[str, np.ndarray]:
    """Float64 numpy copies of ``params`` (numpy arrays or torch tensors)."""
    out = {}
    for key, value in params.items():
        if hasattr(value, "detach"):
            value = value.detach().cpu().numpy()
        out[key] = np.array(value, dtype=np.float64)
    return out


def to_torch(params: Params, dtype: str = "float64", *, requires_grad: bool = False) -> Params:
    """Torch tensors of ``params`` in ``dtype`` ("float32" or "float64")."""
    torch = torch_ops().torch
    torch_dtype = getattr(torch, dtype)
    out = {}
    for key, value in params.items():
        tensor = torch.as_tensor(np.asarray(value), dtype=torch_dtype).clone()
        tensor.requires_grad_(requires_grad)
        out[key] = tensor
    return out
