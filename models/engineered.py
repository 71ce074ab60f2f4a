"""The two engineered baselines: Cartesian mode switching and joint-space mode switching."""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from models.base import ActionMap, ActionMapConfig, register_action_map
from server.kernel.errors import ConfigError
from server.sim.ik import DifferentialIK
from server.sim.kinematics import robot_info

# Twist components, in the order of the 6-vector (v, omega).
_COMPONENT = {"x": 0, "y": 1, "z": 2, "roll": 3, "pitch": 4, "yaw": 5}

# Each mode is (component driven by axis 0, component driven by axis 1, label); None leaves an axis
# unused. Axis 0 is the stick's right (+) / left (-); axis 1 is forward (+) / back (-). Pushing right
# moves the gripper to the robot's right (-y), pushing forward moves it away from the base (+x).
# Signs: a leading "-" reverses that component.
MODE_SETS: dict[str, tuple[tuple[str | None, str | None, str], ...]] = {
    # §4.1.2, after Newman et al.: x-y, z-yaw, roll-pitch.
    "xy_zyaw_rollpitch": (
        ("-y", "x", "x-y"),
        ("-yaw", "z", "z-yaw"),
        ("roll", "pitch", "roll-pitch"),
    ),
    # §4.1.3: six single-axis modes, three translations then three rotations (axis 1 drives each).
    "six_axis": (
        (None, "x", "x"),
        (None, "y", "y"),
        (None, "z", "z"),
        (None, "roll", "roll"),
        (None, "pitch", "pitch"),
        (None, "yaw", "yaw"),
    ),
    # §4.2.1: translation-only, rotation-translation, rotation-only. With two axes per mode these
    # are: planar translation; lift with the gripper's yaw; tilt (roll and pitch).
    "translation_rotation": (
        ("-y", "x", "translation"),
        ("-yaw", "z", "rotation-translation"),
        ("roll", "pitch", "rotation"),
    ),
}


@dataclasses.dataclass(frozen=True)
class CartesianMSConfig(ActionMapConfig):
    """Config of :class:`CartesianModeSwitching`.

    Attributes:
        mode_set: Which of the thesis's mode sets (see ``MODE_SETS``).
        linear_speed: End-effector speed at full deflection, in [m/s].
        angular_speed: End-effector angular speed at full deflection, in [rad/s].
        rotation_frame: Rotations about the world axes or about the gripper's own axes.
        damping: Damped least-squares λ.
    """

    mode_set: Literal["xy_zyaw_rollpitch", "six_axis", "translation_rotation"] = "xy_zyaw_rollpitch"
    linear_speed: float = 0.15
    angular_speed: float = 0.8
    rotation_frame: Literal["world", "tool"] = "tool"
    damping: float = 0.05

    def __post_init__(self) -> None:
        if self.mode_set not in MODE_SETS:
            raise ConfigError(f"unknown mode_set {self.mode_set!r}; valid: {sorted(MODE_SETS)}")
        if self.rotation_frame not in ("world", "tool"):
            raise ConfigError(f"rotation_frame must be 'world' or 'tool', got {self.rotation_frame!r}")
        for field in ("linear_speed", "angular_speed", "damping"):
            value = getattr(self, field)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ConfigError(f"{field} must be a positive finite number, got {value!r}")


def _mode_matrix(spec: tuple[str | None, str | None, str], linear: float, angular: float) -> np.ndarray:
    """The (6, 2) matrix taking the two axes to a twist for one mode."""
    matrix = np.zeros((6, 2))
    for axis, component in enumerate(spec[:2]):
        if component is None:
            continue
        sign = -1.0 if component.startswith("-") else 1.0
        index = _COMPONENT[component.lstrip("-")]
        matrix[index, axis] = sign * (linear if index < 3 else angular)
    return matrix


@register_action_map
class CartesianModeSwitching(ActionMap):
    """Cartesian mode switching: each mode routes the two axes to two twist components, and a
    damped least-squares IK step turns the twist into joint velocities (linear in the input)."""

    name = "cartesian_ms"
    config_class = CartesianMSConfig
    claims = frozenset({"zero_drift", "odd", "linear"})

    def __init__(self, robot: str, config=None) -> None:
        super().__init__(robot, config)
        self.ik = DifferentialIK(robot, damping=self.config.damping)
        modes = MODE_SETS[self.config.mode_set]
        self._labels = [m[2] for m in modes]
        self._matrices = [
            _mode_matrix(m, self.config.linear_speed, self.config.angular_speed) for m in modes
        ]  # each (6, 2)
        self._tool_frame = self.config.rotation_frame == "tool"

    @property
    def state_dim(self) -> int:
        return self.ik.n

    @property
    def n_modes(self) -> int:
        return len(self._matrices)

    def mode_labels(self) -> list[str]:
        return list(self._labels)

    def twist(self, state: np.ndarray, action: np.ndarray, mode: int) -> np.ndarray:
        """World-frame twist (6,) commanded by ``action`` in ``mode`` at ``state``."""
        twist = self._matrices[mode] @ action
        if self._tool_frame and twist[3:].any():
            _, rotation = self.ik.ee_pose(state)
            twist[3:] = rotation @ twist[3:]
        return twist

    def velocity(self, state: np.ndarray, action: np.ndarray, mode: int) -> np.ndarray:
        return self.ik.solve(state, self.twist(state, action, mode))


@dataclasses.dataclass(frozen=True)
class JointMSConfig(ActionMapConfig):
    """Config of :class:`JointModeSwitching`.

    Attributes:
        joint_speed: Joint speed at full deflection, in [rad/s].
    """

    joint_speed: float = 0.6

    def __post_init__(self) -> None:
        value = self.joint_speed
        if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
            raise ConfigError(f"joint_speed must be a positive finite number, got {value!r}")


@register_action_map
class JointModeSwitching(ActionMap):
    """Joint-space mode switching: mode i drives joints 2i+1 (axis 0) and 2i+2 (axis 1).

    A 7-joint arm gets four modes, the last driving joint 7 alone.
    """

    name = "joint_ms"
    config_class = JointMSConfig
    claims = frozenset({"zero_drift", "odd", "linear"})

    def __init__(self, robot: str, config=None) -> None:
        super().__init__(robot, config)
        n = robot_info(robot).n_joints
        self._n = n
        modes = []
        for first in range(0, n, 2):
            matrix = np.zeros((n, 2))  # (n, 2): axes -> joint velocities
            matrix[first, 0] = self.config.joint_speed
            if first + 1 < n:
                matrix[first + 1, 1] = self.config.joint_speed
            modes.append(matrix)
        self._matrices = modes

    @property
    def state_dim(self) -> int:
        return self._n

    @property
    def n_modes(self) -> int:
        return len(self._matrices)

    def mode_labels(self) -> list[str]:
        labels = []
        for i in range(self.n_modes):
            first = 2 * i + 1
            labels.append(f"joints {first}-{first + 1}" if first < self._n else f"joint {first}")
        return labels

    def velocity(self, state: np.ndarray, action: np.ndarray, mode: int) -> np.ndarray:
        return self._matrices[mode] @ action
