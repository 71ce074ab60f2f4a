"""The learned action maps (thesis §3.2, §4.1, §4.2), one module per map.

Importing this package registers ``pca``, ``scl``, ``dpc``, ``noah``, ``cae`` and ``ae_loss`` in
:data:`models.base.ACTION_MAPS`. Train them with :func:`models.training.train_action_map` (or
``teleop-study train``), save and load them with :mod:`models.checkpoint`, and check them with
:mod:`models.verify`. See :mod:`models.learned._base` for units, normalisation and backends.
"""

from models.learned._base import (
    BACKENDS,
    UNTRAINED_SEED,
    UNTRAINED_SPEED_SCALE,
    LearnedActionMap,
    LearnedMapConfig,
    Normalisation,
)
from models.learned.ae_loss import AELossConfig, AELossMap
from models.learned.cae import CAEConfig, CAEMap
from models.learned.dpc import DPCConfig, DPCMap
from models.learned.noah import NOAHConfig, NOAHMap
from models.learned.pca import PCAConfig, PCAMap
from models.learned.scl import SCLConfig, SCLMap

__all__ = [
    "BACKENDS",
    "UNTRAINED_SEED",
    "UNTRAINED_SPEED_SCALE",
    "AELossConfig",
    "AELossMap",
    "CAEConfig",
    "CAEMap",
    "DPCConfig",
    "DPCMap",
    "LearnedActionMap",
    "LearnedMapConfig",
    "NOAHConfig",
    "NOAHMap",
    "Normalisation",
    "PCAConfig",
    "PCAMap",
    "SCLConfig",
    "SCLMap",
]
