"""The one ``ActionMap`` interface and its registry.

An action map turns the participant's 2-axis input into joint velocities (thesis §3.1):

    q_dot = f(x, a, mode)

* ``state`` x: the arm's joint configuration q in [rad], shape (state_dim,).
* ``action`` a: the joystick axes, shape (2,), already clipped to ``‖a‖ ≤ 1`` by the control loop.
* ``mode``: an integer in ``[0, n_modes)``; single-mode maps ignore it.
* returns q_dot in [rad/s], shape (state_dim,). The loop clips it to the robot's velocity and
  position limits and Euler-integrates it: ``x(t+τ) = x(t) + τ f(x(t), a(t))``.

Every map is a registered subclass with a config dataclass (``config_class``). ``claims`` lists the
properties its design guarantees (``"zero_drift"``: f(x, 0) = 0; ``"odd"``: f(x, -a) = -f(x, a);
``"linear"``: f is linear in a), which the contract tests and ``teleop-study verify`` check. A map
that runs on trained weights sets ``requires_checkpoint`` (so a protocol condition must name a
checkpoint) and ``tiny_config``, a small network and fast schedule that the training and checkpoint
contract tests train it with; the engineered maps set neither.

Lifecycle: construct with a robot name (and optionally a config), call :meth:`reset` at the start of
every episode (maps with history, such as DPC's sign guard, clear it), then :meth:`velocity` once
per tick. ``velocity`` must not keep references to its input arrays.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Any, ClassVar

import numpy as np

from server.kernel.errors import ConfigError
from server.kernel.registry import Registry


@dataclasses.dataclass(frozen=True)
class ActionMapConfig:
    """Base for map configs; subclasses add fields. Every field must be JSON-serialisable."""


class ActionMap(abc.ABC):
    """Base class of every action map. See the module docstring for the contract.

    Args:
        robot: Registered robot name the map drives.
        config: The map's config dataclass instance, a dict of its fields, or None for defaults.
    """

    name: ClassVar[str] = ""
    config_class: ClassVar[type[ActionMapConfig]] = ActionMapConfig
    claims: ClassVar[frozenset[str]] = frozenset()
    #: Whether the map runs on trained weights, so that a study condition must name a checkpoint.
    requires_checkpoint: ClassVar[bool] = False
    #: For a map that requires a checkpoint: config fields of a tiny network and fast schedule, for
    #: tests and smoke runs (the defaults stay the thesis's).
    tiny_config: ClassVar[dict[str, Any] | None] = None

    def __init__(self, robot: str, config: ActionMapConfig | dict[str, Any] | None = None) -> None:
        self.robot = robot
        self.config = coerce_config(self.config_class, config, self.name)

    @property
    @abc.abstractmethod
    def state_dim(self) -> int:
        """Dimension of the state x (the arm's joint count)."""

    @property
    @abc.abstractmethod
    def n_modes(self) -> int:
        """Number of modes the participant can switch between (1 for a single-mode map)."""

    @abc.abstractmethod
    def velocity(self, state: np.ndarray, action: np.ndarray, mode: int) -> np.ndarray:
        """Joint velocities in [rad/s], shape (state_dim,), for state (state_dim,) and action (2,)."""

    def mode_labels(self) -> list[str]:
        """Short human-readable names of the modes, for the HUD."""
        return [f"mode {i + 1}" for i in range(self.n_modes)]

    def reset(self) -> None:
        """Forget any history at the start of an episode. Stateless maps do nothing."""

    @property
    def has_history(self) -> bool:
        """Whether the output depends on earlier calls: true for a map that overrides :meth:`reset`
        (DPC's sign guard); a stateless map gives the same output for the same input, always."""
        return type(self).reset is not ActionMap.reset

    def config_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self.config)


def coerce_config(
    config_class: type[ActionMapConfig], config: ActionMapConfig | dict[str, Any] | None, name: str
) -> ActionMapConfig:
    """Build ``config_class`` from a dict, naming unknown or invalid fields in the error."""
    if config is None:
        return config_class()
    if isinstance(config, config_class):
        return config
    if not isinstance(config, dict):
        raise ConfigError(f"config for action map {name!r} must be a mapping, got {type(config).__name__}")
    fields = {f.name for f in dataclasses.fields(config_class)}
    unknown = sorted(set(config) - fields)
    if unknown:
        raise ConfigError(
            f"unknown config field(s) {unknown} for action map {name!r}; valid fields: {sorted(fields)}"
        )
    try:
        return config_class(**config)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"invalid config for action map {name!r}: {exc}") from exc


ACTION_MAPS: Registry[type[ActionMap]] = Registry("action map")


def register_action_map(cls: type[ActionMap]) -> type[ActionMap]:
    """Class decorator: register an action map class under ``cls.name``."""
    ACTION_MAPS.add(cls.name, cls)
    return cls


def make_action_map(
    name: str, robot: str, config: ActionMapConfig | dict[str, Any] | None = None
) -> ActionMap:
    """Construct a registered map by name; an unknown name lists the known ones."""
    return ACTION_MAPS.get(name)(robot, config)


def action_map_names() -> list[str]:
    return ACTION_MAPS.names()


def trained_map_names() -> list[str]:
    """The registered maps that run on trained weights (``requires_checkpoint``), sorted."""
    return [name for name in ACTION_MAPS.names() if ACTION_MAPS.get(name).requires_checkpoint]
