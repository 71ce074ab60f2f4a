"""Training action maps from demonstrations: K seeds, a split by episode, keep the best.

:func:`train_action_map` is what ``teleop-study train`` runs:

1. The episodes are split into training and validation sets *by episode* (never by tick, so the
   validation ticks are not neighbours of training ticks), with the explicit ``seed``.
2. The normalisation (state mean, speed scale) comes from the training episodes only.
3. Seeds ``seed, seed + 1, ..., seed + K - 1`` are trained with the map's own hyper-parameters
   (its config; the defaults are the thesis's) and the one with the lowest validation loss is
   kept (the thesis keeps the best of ten, §4.1.1). Without validation episodes the training loss
   decides.
4. The kept network is turned into a ready :class:`~models.base.ActionMap`.

Engineered maps (``cartesian_ms``, ``joint_ms``) have nothing to learn: they are built from their
config and come back with no losses, so the same command writes a checkpoint for any map.

Losses are in the map's own normalised units (see :mod:`models.learned._base`): squared
reconstruction error per tuple for the autoencoders, eq. 3.2's negative log-likelihood for DPC, the
best-single-mode squared projection residual for PCA. ``val_relative_error`` is comparable across
maps: ``Σ‖q̇ - q̂̇‖² / Σ‖q̇‖²`` on the validation ticks, where q̂̇ is the best the map can produce in
one mode (the projection onto the mode's span for linear maps, the encoder's latent for the others).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import time
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from models.base import ACTION_MAPS, ActionMap, ActionMapConfig, coerce_config
from models.learned import nets
from models.learned._base import LearnedActionMap, Normalisation
from server.kernel.errors import ConfigError, DemonstrationError, TeleopStudyError
from server.kernel.fanout import InProcess, executor_or_local, run_all
from server.sim.demos import DemoSet

#: The thesis keeps the best of ten seeds (§4.1.1).
DEFAULT_SEEDS = 10
#: Fraction of episodes held out for validation (the thesis held out 2 of 5 and 2 of 10).
DEFAULT_VAL_FRACTION = 0.2


class TrainingError(TeleopStudyError):
    """Training produced no usable map (every seed diverged)."""


@dataclass
class SeedResult:
    """One trained seed: its losses (normalised units) and wall-clock seconds."""

    seed: int
    train_loss: float
    val_loss: float | None
    seconds: float


@dataclass
class TrainingResult:
    """The kept map and how it was obtained (``metadata()`` is what the checkpoint records)."""

    action_map: ActionMap
    map_name: str
    robot: str
    task: str
    config: dict[str, Any]
    best_seed: int | None
    train_loss: float | None
    val_loss: float | None
    seeds: list[SeedResult] = field(default_factory=list)
    train_episodes: list[int] = field(default_factory=list)
    val_episodes: list[int] = field(default_factory=list)
    data_hash: str = ""
    n_train_tuples: int = 0
    n_val_tuples: int = 0
    val_relative_error: float | None = None
    train_relative_error: float | None = None
    seconds: float = 0.0
    val_fraction: float = 0.0
    split_seed: int = 0

    def metadata(self) -> dict[str, Any]:
        """JSON-serialisable training record."""
        return {
            "best_seed": self.best_seed,
            "train_loss": self.train_loss,
            "val_loss": self.val_loss,
            "train_relative_error": self.train_relative_error,
            "val_relative_error": self.val_relative_error,
            "seeds": [dataclasses.asdict(s) for s in self.seeds],
            "train_episodes": list(self.train_episodes),
            "val_episodes": list(self.val_episodes),
            "val_fraction": self.val_fraction,
            "split_seed": self.split_seed,
            "n_train_tuples": self.n_train_tuples,
            "n_val_tuples": self.n_val_tuples,
            "data_hash": self.data_hash,
            "seconds": self.seconds,
        }


def demo_hash(demos: DemoSet) -> str:
    """SHA-256 of what training reads: robot, task, joint names, rate and every episode's q and q̇."""
    digest = hashlib.sha256()
    header = {
        "robot": demos.robot,
        "task": demos.task,
        "joint_names": list(demos.joint_names),
        "tick_rate_hz": float(demos.tick_rate_hz),
        "episodes": [e.n_ticks for e in demos.episodes],
    }
    digest.update(json.dumps(header, sort_keys=True).encode())
    for episode in demos.episodes:
        digest.update(np.ascontiguousarray(episode.q, dtype=np.float64).tobytes())
        digest.update(np.ascontiguousarray(episode.qdot, dtype=np.float64).tobytes())
    return digest.hexdigest()


def split_episodes(n_episodes: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Training and validation episode indices (sorted); at least one of each when validating."""
    if not 0.0 <= val_fraction < 1.0:
        raise ConfigError(f"val_fraction must be in [0, 1), got {val_fraction!r}")
    if n_episodes < 1:
        raise DemonstrationError("demonstration set has no episodes")
    if val_fraction == 0.0:
        return list(range(n_episodes)), []
    if n_episodes < 2:
        raise DemonstrationError(
            f"validation by episode needs at least 2 episodes, got {n_episodes}; "
            "record more demonstrations or pass --val-fraction 0"
        )
    n_val = min(max(1, int(round(val_fraction * n_episodes))), n_episodes - 1)
    order = np.random.default_rng(seed).permutation(n_episodes)
    return sorted(int(i) for i in order[n_val:]), sorted(int(i) for i in order[:n_val])


def stack_episodes(demos: DemoSet, indices: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """q (N, n) [rad] and q̇ (N, n) [rad/s] of the given episodes, in order."""
    n = len(demos.joint_names)
    if not indices:
        return np.zeros((0, n)), np.zeros((0, n))
    q = np.concatenate([demos.episodes[i].q for i in indices]).astype(np.float64)
    qdot = np.concatenate([demos.episodes[i].qdot for i in indices]).astype(np.float64)
    return q, qdot


def speed_scale(qdot: np.ndarray, percentile: float) -> float:
    """The ``percentile``-th percentile of the non-zero joint speeds ‖q̇‖ in [rad/s]."""
    speeds = np.linalg.norm(qdot, axis=1)
    moving = speeds[speeds > 1e-9]
    if moving.size == 0:
        raise DemonstrationError("every demonstrated joint velocity is zero; there is nothing to learn")
    return float(np.percentile(moving, percentile))


def relative_reconstruction_error(
    action_map: ActionMap, q: np.ndarray, qdot: np.ndarray, *, actions: np.ndarray | None = None
) -> float | None:
    """``Σ‖q̇ - q̂̇‖² / Σ‖q̇‖²`` over the tuples (q (N, n), q̇ (N, n)), best single mode per tuple.

    With ``actions`` (N, 2), q̂̇ = f(q, a) in mode 0. Without, the map must claim "linear": q̂̇ is the
    least-squares projection of q̇ onto each mode's two columns ``f(q, e_1), f(q, e_2)`` and the
    best mode is taken. Returns None for a nonlinear map without actions, or without tuples.
    """
    if len(q) == 0:
        return None
    total = float(np.sum(qdot**2))
    if total == 0.0:
        return None
    residual = 0.0
    if actions is not None:
        for x, xd, a in zip(q, qdot, actions):
            action_map.reset()
            residual += float(np.sum((xd - action_map.velocity(x, a, 0)) ** 2))
        return residual / total
    if "linear" not in action_map.claims:
        return None
    eye = np.eye(2)
    for x, xd in zip(q, qdot):
        best = np.inf
        for mode in range(action_map.n_modes):
            action_map.reset()
            basis = np.stack([action_map.velocity(x, eye[j], mode) for j in range(2)], axis=1)  # (n, 2)
            coefficients, *_ = np.linalg.lstsq(basis, xd, rcond=None)
            best = min(best, float(np.sum((xd - basis @ coefficients) ** 2)))
        residual += best
    action_map.reset()
    return residual / total


def _progress_bar(enabled: bool, total: int, name: str):
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=f"train {name}",
        unit="epoch",
        disable=not enabled,
        file=sys.stderr,
        dynamic_ncols=True,
        leave=True,
    )


def _fit_seed(map_cls, data: dict[str, Any], run_seed: int, on_epoch=None) -> tuple[SeedResult, Any]:
    """Train one seed of ``map_cls`` on ``data`` (the fit's arrays and config): one unit of work."""
    outcome = map_cls.fit(**data, seed=run_seed, progress=on_epoch)
    return SeedResult(run_seed, outcome.train_loss, outcome.val_loss, outcome.seconds), outcome


def _epoch_callback(bar, name: str, run_seed: int, run: int, n_runs: int):
    """The ``progress`` callback of one seed's fit: the epoch bar with the current loss."""

    def on_epoch(epoch: int, loss: float) -> None:
        bar.set_description(f"train {name} seed {run_seed} ({run + 1}/{n_runs})", refresh=False)
        bar.update(1)
        bar.set_postfix(loss=f"{loss:.4g}", refresh=False)

    return on_epoch


def train_action_map(
    name: str,
    demos: DemoSet,
    *,
    config: ActionMapConfig | dict[str, Any] | None = None,
    seeds: int = DEFAULT_SEEDS,
    seed: int = 0,
    val_fraction: float = DEFAULT_VAL_FRACTION,
    epochs: int | None = None,
    progress: bool = False,
    backend: str = "numpy",
    executor: Executor | None = None,
) -> TrainingResult:
    """Train map ``name`` on ``demos`` and keep the best of ``seeds`` seeds by validation loss.

    Args:
        name: Registered action-map name.
        demos: The demonstrations (see :func:`server.sim.demos.load_demos`).
        config: The map's config (dataclass or dict of fields); None for the thesis defaults.
        seeds: K, the number of seeds trained (seeds ``seed .. seed + K - 1``).
        seed: First training seed, and the seed of the episode split.
        val_fraction: Fraction of episodes held out for validation, in [0, 1).
        epochs: Overrides ``config.epochs`` when given.
        progress: Show a tqdm progress bar with the current loss on stderr.
        backend: Run-time backend of the returned map ("numpy" or "torch").
        executor: Where the seeds train, one unit each (e.g. a Ray cluster, :mod:`server.cluster`);
            default here, one after another. The same seeds give the same weights anywhere.
    """
    map_cls = ACTION_MAPS.get(name)
    cfg = coerce_config(map_cls.config_class, config, name)
    if epochs is not None:
        if not isinstance(epochs, int) or epochs < 1:
            raise ConfigError(f"epochs must be an integer >= 1, got {epochs!r}")
        if any(f.name == "epochs" for f in dataclasses.fields(cfg)):
            cfg = dataclasses.replace(cfg, epochs=epochs)
    if not isinstance(seeds, int) or seeds < 1:
        raise ConfigError(f"seeds must be an integer >= 1, got {seeds!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    stopwatch_start = time.perf_counter()
    train_idx, val_idx = split_episodes(len(demos.episodes), val_fraction, seed)
    q_train, qdot_train = stack_episodes(demos, train_idx)
    q_val, qdot_val = stack_episodes(demos, val_idx)
    record = dict(
        map_name=name,
        robot=demos.robot,
        task=demos.task,
        config=json.loads(json.dumps(dataclasses.asdict(cfg))),
        train_episodes=train_idx,
        val_episodes=val_idx,
        data_hash=demo_hash(demos),
        n_train_tuples=int(len(q_train)),
        n_val_tuples=int(len(q_val)),
        val_fraction=float(val_fraction),
        split_seed=seed,
    )

    if not issubclass(map_cls, LearnedActionMap):
        action_map = map_cls(demos.robot, cfg)
        if action_map.state_dim != len(demos.joint_names):
            raise DemonstrationError(
                f"demonstrations have {len(demos.joint_names)} joints but {name!r} for robot "
                f"{demos.robot!r} has {action_map.state_dim}"
            )
        return TrainingResult(
            action_map=action_map,
            best_seed=None,
            train_loss=None,
            val_loss=None,
            seconds=time.perf_counter() - stopwatch_start,
            val_relative_error=relative_reconstruction_error(action_map, q_val, qdot_val),
            train_relative_error=relative_reconstruction_error(action_map, q_train, qdot_train),
            **record,
        )

    state_dim = q_train.shape[1]
    state_mean = q_train.mean(axis=0)
    scale = speed_scale(qdot_train, cfg.speed_percentile)
    x_train = q_train - state_mean
    xdot_train = qdot_train / scale
    x_val = q_val - state_mean if len(q_val) else None
    xdot_val = qdot_val / scale if len(q_val) else None

    epochs_per_seed = 1 if map_cls.closed_form else cfg.epochs
    n_runs = 1 if map_cls.closed_form else seeds  # a closed-form fit is the same for every seed
    data = dict(state_dim=state_dim, config=cfg, x_train=x_train, xdot_train=xdot_train, x_val=x_val, xdot_val=xdot_val)
    with executor_or_local(executor) as pool:
        here = isinstance(pool, InProcess)  # the epoch bar can follow only a fit in this process
        bar = _progress_bar(progress and here, n_runs * epochs_per_seed, name)
        calls = [(_fit_seed, map_cls, data, seed + run, _epoch_callback(bar, name, seed + run, run, n_runs) if here else None)
                 for run in range(n_runs)]
        with bar:
            results: list[tuple[SeedResult, Any]] = run_all(pool, calls, f"train {name}", progress and not here)

    def selection_key(item: tuple[SeedResult, Any]) -> tuple[float, int]:
        result = item[0]
        loss = result.val_loss if result.val_loss is not None else result.train_loss
        return (loss if np.isfinite(loss) else np.inf, result.seed)

    best, outcome = min(results, key=selection_key)
    if not np.isfinite(selection_key((best, outcome))[0]):
        raise TrainingError(
            f"training {name!r} diverged for every seed ({', '.join(str(r.seed) for r, _ in results)}); "
            "try a smaller learning_rate (--set learning_rate=...)"
        )
    latent = map_cls.latent_scale_for(outcome.params, x_train, xdot_train, cfg.speed_percentile)
    normalisation = Normalisation(state_mean, scale, latent)
    action_map = map_cls.from_trained(
        demos.robot, cfg, map_cls.runtime_params(outcome.params), normalisation, backend=backend
    )

    def relative_error(q: np.ndarray, qdot: np.ndarray) -> float | None:
        if not len(q):
            return None
        if "linear" in action_map.claims:
            return relative_reconstruction_error(action_map, q, qdot)
        params = nets.to_numpy64(outcome.params)
        latents = map_cls.encode(nets.NUMPY, params, q - state_mean, qdot / scale)
        if latents is None:
            return None
        return relative_reconstruction_error(action_map, q, qdot, actions=latents / latent)

    return TrainingResult(
        action_map=action_map,
        best_seed=best.seed,
        train_loss=best.train_loss,
        val_loss=best.val_loss,
        seeds=[r for r, _ in results],
        seconds=time.perf_counter() - stopwatch_start,
        val_relative_error=relative_error(q_val, qdot_val),
        train_relative_error=relative_error(q_train, qdot_train),
        **record,
    )
