"""Registered robots. Importing this package registers every built-in robot."""

from server.sim.robots import gen3_lite as _gen3_lite  # noqa: F401  (registers "gen3_lite")
from server.sim.robots import panda as _panda  # noqa: F401  (registers "panda")
from server.sim.robots.base import (
    ROBOTS,
    RobotDefinition,
    RobotInfo,
    get_robot,
    register_robot,
    robot_names,
)

__all__ = ["ROBOTS", "RobotDefinition", "RobotInfo", "get_robot", "register_robot", "robot_names"]
