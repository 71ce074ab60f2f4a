"""Action maps: the interface, the engineered baselines and the learned maps.

Importing this package registers every built-in map. A new map is one module with
``@register_action_map`` and its config dataclass (``base.py`` has the interface; a learned map
derives from ``learned._base.LearnedActionMap``, an autoencoded one from ``learned.scl.EncodedMap``).
It sits above ``server/sim`` and imports no web, API, live or pilot module (``tests/test_architecture.py``).
"""

from models import engineered as _engineered  # noqa: F401  (registers cartesian_ms, joint_ms)
from models import learned as _learned  # noqa: F401  (registers pca, scl, dpc, noah, cae, ae_loss)
from models.base import (
    ACTION_MAPS,
    ActionMap,
    ActionMapConfig,
    action_map_names,
    make_action_map,
    register_action_map,
)
from models.checkpoint import CheckpointError, load_action_map, save_action_map

__all__ = [
    "ACTION_MAPS",
    "ActionMap",
    "ActionMapConfig",
    "CheckpointError",
    "action_map_names",
    "load_action_map",
    "make_action_map",
    "register_action_map",
    "save_action_map",
]
