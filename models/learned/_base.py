"""What every learned action map shares: its config base, normalisation, weights and run-time path.

Units and normalisation (the same for every learned map):

* The network sees the centred state ``x_n = q - state_mean`` in [rad] (centred, not rescaled, so a
  Lipschitz bound on the network is a bound per radian of joint motion).
* It produces normalised velocities ``ẋ_n = q̇ / speed_scale``. ``speed_scale`` [rad/s] is the
  ``speed_percentile``-th percentile (95 by default) of the demonstrated joint speeds ``‖q̇‖``, so one
  scalar keeps joint space isotropic and orthonormal bases stay orthonormal in [rad/s].
* The map returns ``speed_scale · ẋ_n``. For the linear maps with orthonormal modes (PCA, SCL, DPC)
  this means ``‖f(x, a)‖ = speed_scale · ‖a‖``: a full stick deflection moves the arm at the
  95th-percentile demonstrated speed.
* Maps with an encoder latent (NOAH, CAE, AE-loss) also have ``latent_scale``: the same percentile of
  the encoder's latent norms on the training data. The decoder is fed ``latent_scale · a``, so a full
  deflection reaches the 95th-percentile demonstrated latent. Scaling by a positive scalar keeps odd
  maps odd and zero-drift maps zero-drift.

A map built as ``Map(robot, config)`` without weights gets deterministic *untrained* weights (numpy
seed :data:`UNTRAINED_SEED`, centred on the robot's home pose, ``speed_scale`` =
:data:`UNTRAINED_SPEED_SCALE`); ``trained`` is then False. Studies load trained maps with
:func:`models.load_action_map`.

Run time: ``backend="numpy"`` (the default) evaluates the trained weights in float64 numpy;
``backend="torch"`` evaluates the same functional network with float64 tensors under
``torch.inference_mode()``. Both are deterministic; numpy is about twice as fast at batch 1 (see
``python -m models.learned.benchmark``). Neither changes torch's global thread settings: at batch 1
torch does not split work across threads anyway.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from models.base import ActionMap, ActionMapConfig
from models.learned import nets
from models.learned.fitting import fit_network
from server.kernel.errors import ConfigError, InvalidInputError

Backend = Literal["numpy", "torch"]
BACKENDS: tuple[str, ...] = ("numpy", "torch")

#: numpy seed of the weights of a map built without trained weights.
UNTRAINED_SEED = 0
#: speed_scale [rad/s] of a map built without trained weights.
UNTRAINED_SPEED_SCALE = 0.5


def _as_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


@dataclass(frozen=True)
class LearnedMapConfig(ActionMapConfig):
    """Training hyper-parameters shared by the learned maps (subclasses set the thesis defaults).

    Attributes:
        epochs: Passes over the training tuples.
        learning_rate: Adam step size.
        batch_size: Tuples per mini-batch.
        lipschitz: Bound L on the run-time network's Lipschitz constant in its input, enforced by
            spectral-norm projection after every step (Gouk et al.); None for no bound.
        speed_percentile: Percentile of demonstrated speeds (and latent norms) that a full stick
            deflection reaches, in (0, 100].
    """

    epochs: int = 500
    learning_rate: float = 1e-3
    batch_size: int = 256
    lipschitz: float | None = None
    speed_percentile: float = 95.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _as_tuple(getattr(self, f.name)))
        if not isinstance(self.epochs, int) or self.epochs < 1:
            raise ConfigError(f"epochs must be an integer >= 1, got {self.epochs!r}")
        if not isinstance(self.batch_size, int) or self.batch_size < 1:
            raise ConfigError(f"batch_size must be an integer >= 1, got {self.batch_size!r}")
        if not (isinstance(self.learning_rate, (int, float)) and np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ConfigError(f"learning_rate must be a finite number > 0, got {self.learning_rate!r}")
        if self.lipschitz is not None and not (
            isinstance(self.lipschitz, (int, float)) and np.isfinite(self.lipschitz) and self.lipschitz > 0
        ):
            raise ConfigError(f"lipschitz must be None or a finite number > 0, got {self.lipschitz!r}")
        if not (isinstance(self.speed_percentile, (int, float)) and 0 < self.speed_percentile <= 100):
            raise ConfigError(f"speed_percentile must be in (0, 100], got {self.speed_percentile!r}")

    @staticmethod
    def _check_sizes(name: str, sizes: Any, *, allow_empty: bool = False) -> None:
        if not isinstance(sizes, tuple) or not all(isinstance(s, int) and s >= 1 for s in sizes):
            raise ConfigError(f"{name} must be a list of positive layer widths, got {sizes!r}")
        if not sizes and not allow_empty:
            raise ConfigError(f"{name} must name at least one hidden layer")


@dataclass(frozen=True)
class Normalisation:
    """How a map turns physical units into network units (see the module docstring).

    Attributes:
        state_mean: Subtracted from q, in [rad], shape (n,).
        speed_scale: Joint speed of a unit normalised velocity, in [rad/s].
        latent_scale: Multiplies the action before decoding (1 for maps without an encoder latent).
    """

    state_mean: np.ndarray
    speed_scale: float
    latent_scale: float = 1.0

    def __post_init__(self) -> None:
        mean = np.array(self.state_mean, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "state_mean", mean)
        object.__setattr__(self, "speed_scale", float(self.speed_scale))
        object.__setattr__(self, "latent_scale", float(self.latent_scale))
        if not np.all(np.isfinite(mean)):
            raise ConfigError("state_mean must be finite")
        if not (np.isfinite(self.speed_scale) and self.speed_scale > 0):
            raise ConfigError(f"speed_scale must be a finite number > 0 rad/s, got {self.speed_scale!r}")
        if not (np.isfinite(self.latent_scale) and self.latent_scale > 0):
            raise ConfigError(f"latent_scale must be a finite number > 0, got {self.latent_scale!r}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "state_mean": [float(v) for v in self.state_mean],
            "speed_scale": self.speed_scale,
            "latent_scale": self.latent_scale,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Normalisation:
        return cls(
            state_mean=np.asarray(data["state_mean"], dtype=np.float64),
            speed_scale=float(data["speed_scale"]),
            latent_scale=float(data.get("latent_scale", 1.0)),
        )


class LearnedActionMap(ActionMap):
    """Base of the learned maps: weights, normalisation, the run-time path and the training hooks.

    Args:
        robot: Registered robot name.
        config: The map's config (dataclass, dict or None for the thesis defaults).
        weights: Run-time parameters by name (see the map's docstring), or None for untrained ones.
        normalisation: Required with ``weights``; see :class:`Normalisation`.
        backend: "numpy" (default) or "torch" run-time evaluation.
    """

    config_class: ClassVar[type[LearnedMapConfig]] = LearnedMapConfig
    #: Config fields that only affect run time and may be overridden when loading a checkpoint.
    runtime_fields: ClassVar[frozenset[str]] = frozenset()
    #: Whether the map decodes an encoder latent (and so uses ``latent_scale``).
    uses_latent: ClassVar[bool] = False
    #: True for maps fitted in closed form (PCA): one run, whatever the seed count.
    closed_form: ClassVar[bool] = False
    #: Prefix of the parameters needed at run time; the rest (the encoder) is dropped after training.
    runtime_prefixes: ClassVar[tuple[str, ...]] = ("dec.",)
    #: Every learned map runs on trained weights, so a protocol condition must name its checkpoint.
    requires_checkpoint: ClassVar[bool] = True

    def __init__(
        self,
        robot: str,
        config: LearnedMapConfig | dict[str, Any] | None = None,
        *,
        weights: dict[str, Any] | None = None,
        normalisation: Normalisation | None = None,
        backend: Backend = "numpy",
    ) -> None:
        super().__init__(robot, config)
        if backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
        if weights is None:
            from server.sim.kinematics import robot_info

            info = robot_info(robot)
            rng = np.random.default_rng(UNTRAINED_SEED)
            weights = self.runtime_params(self.init_params(info.n_joints, self.config, rng))
            normalisation = Normalisation(np.asarray(info.q_home), UNTRAINED_SPEED_SCALE, 1.0)
            self.trained = False
        else:
            if normalisation is None:
                raise ConfigError(f"action map {self.name!r}: trained weights need their normalisation")
            self.trained = True
        self.normalisation = normalisation
        self._stored = {key: np.array(value) for key, value in self._to_numpy(weights).items()}
        self._params = nets.to_numpy64(self._stored)
        self._state_dim = int(normalisation.state_mean.shape[0])
        self._mean = normalisation.state_mean.reshape(1, -1)
        self._speed = normalisation.speed_scale
        self._latent = normalisation.latent_scale if self.uses_latent else 1.0
        self.check_params(self._params, self._state_dim)
        self.backend = backend
        self._torch_params = nets.to_torch(self._params, "float64") if backend == "torch" else None
        self._validate_runtime()

    # -- construction ---------------------------------------------------------------------------

    @classmethod
    def from_trained(
        cls,
        robot: str,
        config: LearnedMapConfig | dict[str, Any] | None,
        weights: dict[str, Any],
        normalisation: Normalisation | dict[str, Any],
        *,
        backend: Backend = "numpy",
    ) -> LearnedActionMap:
        """A ready map from trained weights (numpy arrays or torch tensors) and their normalisation."""
        if isinstance(normalisation, dict):
            normalisation = Normalisation.from_dict(normalisation)
        return cls(robot, config, weights=weights, normalisation=normalisation, backend=backend)

    @staticmethod
    def _to_numpy(weights: dict[str, Any]) -> dict[str, np.ndarray]:
        out = {}
        for key, value in weights.items():
            if hasattr(value, "detach"):
                value = value.detach().cpu().numpy()
            out[key] = np.asarray(value)
        return out

    def export_weights(self) -> dict[str, np.ndarray]:
        """The run-time parameters as stored (float32 for trained networks), copies."""
        return {key: value.copy() for key, value in self._stored.items()}

    def with_backend(self, backend: Backend) -> LearnedActionMap:
        """The same map evaluated by another backend."""
        clone = type(self)(
            self.robot, self.config, weights=self._stored, normalisation=self.normalisation, backend=backend
        )
        clone.trained = self.trained
        return clone

    def _validate_runtime(self) -> None:
        """Subclass hook: check run-time config against the weights (e.g. mode count)."""

    # -- the ActionMap interface ------------------------------------------------------------------

    @property
    def state_dim(self) -> int:
        return self._state_dim

    @property
    def n_modes(self) -> int:
        return 1

    def velocity(self, state: np.ndarray, action: np.ndarray, mode: int) -> np.ndarray:
        """Joint velocities in [rad/s], shape (n,), for state q (n,) [rad] and action (2,)."""
        x = np.asarray(state, dtype=np.float64)
        if x.shape != (self._state_dim,):
            raise InvalidInputError(f"state must have shape ({self._state_dim},), got {x.shape}")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise InvalidInputError(f"action must have shape (2,), got {a.shape}")
        if not 0 <= int(mode) < self.n_modes:
            raise InvalidInputError(f"mode must be in [0, {self.n_modes}), got {mode!r}")
        x_n = x.reshape(1, -1) - self._mean
        a_n = a.reshape(1, 2) * self._latent
        if self._torch_params is None:
            out = self.decode(nets.NUMPY, self._params, x_n, a_n, int(mode))
        else:
            out = self._decode_torch(x_n, a_n, int(mode))
        return np.asarray(out, dtype=np.float64).reshape(-1) * self._speed

    def _decode_torch(self, x_n: np.ndarray, a_n: np.ndarray, mode: int) -> np.ndarray:
        ops = nets.torch_ops()
        torch = ops.torch
        with torch.inference_mode():
            out = self.decode(ops, self._torch_params, torch.from_numpy(x_n), torch.from_numpy(a_n), mode)
            return out if isinstance(out, np.ndarray) else out.numpy()

    def mode_labels(self) -> list[str]:
        return [self.name.upper() if self.n_modes == 1 else f"mode {i + 1}" for i in range(self.n_modes)]

    # -- per-map hooks ----------------------------------------------------------------------------

    def decode(self, ops, params: nets.Params, x_n, a_n, mode: int):
        """Normalised velocities (B, n) for centred states (B, n) and scaled actions (B, 2)."""
        raise NotImplementedError

    @classmethod
    def init_params(cls, state_dim: int, config: LearnedMapConfig, rng: np.random.Generator) -> nets.Params:
        """Every parameter (run-time and encoder), float32, drawn from ``rng``."""
        raise NotImplementedError

    @classmethod
    def check_params(cls, params: nets.Params, state_dim: int) -> None:
        """Raise ConfigError when ``params`` do not fit a ``state_dim``-joint map."""
        for key in cls.required_keys():
            if key not in params:
                raise ConfigError(f"action map {cls.name!r}: weights are missing {key!r}")

    @classmethod
    def required_keys(cls) -> tuple[str, ...]:
        return ()

    @classmethod
    def runtime_params(cls, params: nets.Params) -> nets.Params:
        """The subset of ``params`` needed at run time."""
        return {k: v for k, v in params.items() if k.startswith(cls.runtime_prefixes)}

    @classmethod
    def constrained_keys(cls, params: nets.Params) -> list[str]:
        """Weight matrices that the Lipschitz bound constrains (the run-time network's layers)."""
        return sorted(k for k in cls.runtime_params(params) if k.endswith(".weight"))

    @classmethod
    def training_loss(cls, ops, params: nets.Params, x_n, xdot_n, config: LearnedMapConfig):
        """The map's objective on a batch (torch scalar), in normalised units."""
        raise NotImplementedError

    @classmethod
    def encode(cls, ops, params: nets.Params, x_n, xdot_n):
        """Encoder latents (B, 2) for maps trained as autoencoders; None for the others."""
        return None

    #: Train one seed on normalised tuples (x_n (N, n) [rad], ẋ_n (N, n)); see
    #: :func:`models.learned.fitting.fit_network`, whose keyword arguments it takes.
    fit = classmethod(fit_network)

    @classmethod
    def latent_scale_for(
        cls, params: nets.Params, x_n: np.ndarray, xdot_n: np.ndarray, percentile: float
    ) -> float:
        """``latent_scale``: the percentile of encoder latent norms on the training tuples."""
        if not cls.uses_latent:
            return 1.0
        latent = cls.encode(nets.NUMPY, nets.to_numpy64(params), x_n, xdot_n)
        scale = float(np.percentile(np.linalg.norm(latent, axis=1), percentile))
        return max(scale, 1e-6)


def weights_mismatch(name: str, params: nets.Params, state_dim: int) -> ConfigError:
    """The error for weights whose shapes do not fit a ``state_dim``-joint arm."""
    shapes = {k: tuple(v.shape) for k, v in params.items() if k.endswith(".weight")}
    return ConfigError(f"action map {name!r}: weights {shapes} do not fit a {state_dim}-joint arm")


def check_mlp(name: str, params: nets.Params, prefix: str, n_in: int, n_out: int, state_dim: int) -> None:
    """Raise ConfigError unless MLP ``prefix`` maps ``n_in`` features to ``n_out``."""
    if mlp_width(name, params, prefix, n_in, state_dim) != n_out:
        raise weights_mismatch(name, params, state_dim)


def mlp_width(name: str, params: nets.Params, prefix: str, n_in: int, state_dim: int) -> int:
    """The number of outputs of MLP ``prefix``; ConfigError unless it has layers and takes ``n_in`` features."""
    depth = nets.mlp_depth(params, prefix)
    if depth == 0 or params[f"{prefix}.0.weight"].shape[1] != n_in:
        raise weights_mismatch(name, params, state_dim)
    return params[f"{prefix}.{depth - 1}.weight"].shape[0]
