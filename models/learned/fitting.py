"""The training loop shared by the network maps: one seed, mini-batch Adam, optional Lipschitz bound.

What a fit returns (:class:`FitOutcome`) is defined here, so that :mod:`models.learned._base`,
whose ``fit`` hook calls :func:`fit_network`, imports this module and not the other way round.

Everything random comes from the explicit ``seed``: the initial weights (numpy), the mini-batch order
(a torch generator) and the power-iteration vectors of the spectral projection. Given the same data,
config and seed, training is bit-for-bit repeatable.

Threads: the networks are small (batches of 256 through 256-unit layers), where torch's intra-op
threads cost more in synchronisation than they save — on a loaded two-core machine a single
``tanh`` took 5.6 ms with two threads and 29 µs with one. Training therefore runs with
``torch.set_num_threads(threads)`` (1 by default) and restores the previous setting afterwards.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from models.learned import nets
from models.learned.lipschitz import SpectralProjector, layer_bound_for

if TYPE_CHECKING:  # a type only: _base imports this module for its fit()
    from models.learned._base import LearnedMapConfig

#: Tuples per chunk when evaluating a loss over a whole split (bounds memory, not results).
EVAL_CHUNK = 4096


@dataclass
class FitOutcome:
    """Result of fitting one seed.

    Attributes:
        params: Every trained parameter (encoder included), float32 numpy arrays.
        train_loss: Final training objective (network units, see the map's ``training_loss``).
        val_loss: Final objective on the validation tuples, or None without validation data.
        history: (epoch, training loss) pairs, one per reported epoch.
        seconds: Wall-clock training time.
    """

    params: dict[str, np.ndarray]
    train_loss: float
    val_loss: float | None
    history: list[tuple[int, float]]
    seconds: float


ProgressCallback = Callable[[int, float], None]


def timed() -> Callable[[], float]:
    """A stopwatch: call the result to get seconds since this call."""
    start = time.perf_counter()
    return lambda: time.perf_counter() - start


@contextlib.contextmanager
def torch_threads(threads: int):
    """Temporarily set torch's intra-op thread count."""
    torch = nets.torch_ops().torch
    previous = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def evaluate_loss(map_cls, params: nets.Params, x, xdot, config: LearnedMapConfig) -> float:
    """Mean objective over all tuples of (x, xdot) (torch tensors), without gradients."""
    ops = nets.torch_ops()
    torch = ops.torch
    total, count = 0.0, 0
    with torch.no_grad():
        for start in range(0, x.shape[0], EVAL_CHUNK):
            xb, yb = x[start : start + EVAL_CHUNK], xdot[start : start + EVAL_CHUNK]
            total += float(map_cls.training_loss(ops, params, xb, yb, config)) * xb.shape[0]
            count += xb.shape[0]
    return total / max(count, 1)


def fit_network(
    map_cls,
    *,
    state_dim: int,
    config: LearnedMapConfig,
    x_train: np.ndarray,
    xdot_train: np.ndarray,
    x_val: np.ndarray | None,
    xdot_val: np.ndarray | None,
    seed: int,
    progress: ProgressCallback | None = None,
    threads: int = 1,
) -> FitOutcome:
    """Train ``map_cls``'s network for ``config.epochs`` epochs and return its weights and losses.

    Args:
        map_cls: A :class:`~models.learned._base.LearnedActionMap` subclass.
        state_dim: n, the joint count.
        config: Hyper-parameters (epochs, learning rate, batch size, Lipschitz bound, ...).
        x_train: Centred training states in [rad], shape (N, n).
        xdot_train: Normalised training velocities, shape (N, n).
        x_val: Validation states, shape (M, n), or None.
        xdot_val: Validation velocities, shape (M, n), or None.
        seed: Seed of the initial weights, batch order and power iteration.
        progress: Called as ``progress(epoch, mean training loss of that epoch)`` after every epoch.
        threads: torch intra-op threads while training (see the module docstring).
    """
    with torch_threads(threads):
        return _fit(map_cls, state_dim, config, x_train, xdot_train, x_val, xdot_val, seed, progress)


def _fit(map_cls, state_dim, config, x_train, xdot_train, x_val, xdot_val, seed, progress) -> FitOutcome:
    ops = nets.torch_ops()
    torch = ops.torch
    stopwatch = timed()
    rng = np.random.default_rng(seed)
    params = nets.to_torch(map_cls.init_params(state_dim, config, rng), "float32", requires_grad=True)
    # fused: one kernel per step; 2.5x faster than the default on CPU for these sizes.
    optimiser = torch.optim.Adam(list(params.values()), lr=config.learning_rate, fused=True)
    projector = None
    if config.lipschitz is not None:
        keys = map_cls.constrained_keys(params)
        projector = SpectralProjector(
            [params[k] for k in keys], layer_bound_for(config.lipschitz, len(keys)), seed=seed
        )
        projector.project_exact()

    xt = torch.as_tensor(x_train, dtype=torch.float32)
    yt = torch.as_tensor(xdot_train, dtype=torch.float32)
    generator = torch.Generator().manual_seed(int(seed))
    n = xt.shape[0]
    history: list[tuple[int, float]] = []
    for epoch in range(config.epochs):
        order = torch.randperm(n, generator=generator)
        running, seen = 0.0, 0
        for start in range(0, n, config.batch_size):
            index = order[start : start + config.batch_size]
            loss = map_cls.training_loss(ops, params, xt[index], yt[index], config)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            if projector is not None:
                projector.step()
            running += float(loss.detach()) * index.shape[0]
            seen += index.shape[0]
        epoch_loss = running / max(seen, 1)
        history.append((epoch, epoch_loss))
        if progress is not None:
            progress(epoch, epoch_loss)
    if projector is not None:
        projector.project_exact()

    train_loss = evaluate_loss(map_cls, params, xt, yt, config)
    val_loss = None
    if x_val is not None and xdot_val is not None and len(x_val):
        val_loss = evaluate_loss(
            map_cls,
            params,
            torch.as_tensor(x_val, dtype=torch.float32),
            torch.as_tensor(xdot_val, dtype=torch.float32),
            config,
        )
    trained = {k: v.detach().numpy().astype(np.float32) for k, v in params.items()}
    return FitOutcome(trained, train_loss, val_loss, history, stopwatch())
