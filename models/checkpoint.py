"""Action-map checkpoints: one file per map, for any registered map.

A checkpoint is a ``torch.save`` of a plain dict (read back with ``torch.load(weights_only=True)``,
so loading never runs pickled code)::

    format          "teleop-study-action-map"
    format_version  1
    map             registered map name, e.g. "dpc"
    config          the map's config fields (JSON types)
    robot, task     what the map was trained for (task is None for an engineered map saved alone)
    state_dim       joint count n
    n_modes         mode count at save time
    claims          the map's claimed properties
    weights         {name: tensor} run-time parameters (float32 networks, float64 PCA); {} for
                    engineered maps, which save only their config
    normalisation   {"state_mean": [n floats], "speed_scale": rad/s, "latent_scale": float} or None
    trained         False for a learned map saved with its untrained initial weights
    train_loss, val_loss, data_hash    copied from ``training`` for quick inspection
    training        the training record (seeds, split, losses, tuple counts, seconds) or None
    versions        {"teleop_study", "torch", "numpy", "python"}
    created_utc     ISO 8601 time of saving

:func:`load_action_map` is the normal way to get a ready map.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import platform
from pathlib import Path
from typing import Any

import numpy as np

from models.base import ACTION_MAPS, ActionMap, coerce_config
from server.kernel.errors import TeleopStudyError

FORMAT = "teleop-study-action-map"
FORMAT_VERSION = 1


class CheckpointError(TeleopStudyError):
    """A checkpoint file is missing, is not a checkpoint, or does not fit what was asked for."""


def _versions() -> dict[str, str]:
    import torch

    from server import __version__

    return {
        "teleop_study": __version__,
        "torch": str(torch.__version__),
        "numpy": str(np.__version__),
        "python": platform.python_version(),
    }


def _json_clean(value: Any) -> Any:
    """``value`` with tuples as lists and numpy scalars as Python numbers (JSON types only)."""
    return json.loads(json.dumps(value, default=lambda o: o.item() if hasattr(o, "item") else str(o)))


def checkpoint_payload(
    action_map: ActionMap, *, task: str | None = None, training: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The dict that :func:`save_action_map` writes (weights as torch tensors)."""
    import torch

    from models.learned._base import LearnedActionMap

    weights: dict[str, Any] = {}
    normalisation = None
    trained = True
    if isinstance(action_map, LearnedActionMap):
        weights = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in action_map.export_weights().items()}
        normalisation = action_map.normalisation.to_dict()
        trained = bool(action_map.trained)
    training = _json_clean(training) if training is not None else None
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "map": action_map.name,
        "config": _json_clean(dataclasses.asdict(action_map.config)),
        "robot": action_map.robot,
        "task": task,
        "state_dim": int(action_map.state_dim),
        "n_modes": int(action_map.n_modes),
        "claims": sorted(action_map.claims),
        "weights": weights,
        "normalisation": normalisation,
        "trained": trained,
        "train_loss": None if training is None else training.get("train_loss"),
        "val_loss": None if training is None else training.get("val_loss"),
        "data_hash": None if training is None else training.get("data_hash"),
        "training": training,
        "versions": _versions(),
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def save_action_map(
    action_map: ActionMap,
    path: str | Path,
    *,
    task: str | None = None,
    training: dict[str, Any] | None = None,
) -> Path:
    """Write ``action_map`` (any registered map) to one checkpoint file and return its path.

    Args:
        action_map: The map; learned maps save their weights, engineered maps only their config.
        path: Output file (its directory is created). ``.pt`` is the customary suffix.
        task: The task the map was made for.
        training: A training record, e.g. :meth:`models.training.TrainingResult.metadata`.
    """
    import torch

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(checkpoint_payload(action_map, task=task, training=training), out)
    return out


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint dict in ``path``; CheckpointError if it is missing or not a checkpoint."""
    import torch

    file = Path(path)
    if not file.is_file():
        raise CheckpointError(f"{file}: no such checkpoint file")
    hint = "write one with `teleop-study train MAP --demos DIR --out FILE`"
    try:
        payload = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch.load raises many types for foreign files (pickle, zip, EOF...)
        raise CheckpointError(f"{file} is not a teleop-study action-map checkpoint; {hint}") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{file} is not a teleop-study action-map checkpoint; {hint}")
    version = payload.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{file} is a version {version!r} checkpoint; this teleop-study reads version {FORMAT_VERSION}"
        )
    missing = [k for k in ("map", "config", "robot", "state_dim", "weights") if k not in payload]
    if missing:
        raise CheckpointError(f"{file} is a damaged checkpoint: it lacks {', '.join(missing)}")
    return payload


def action_map_from_payload(
    payload: dict[str, Any],
    *,
    robot: str | None = None,
    overrides: dict[str, Any] | None = None,
    backend: str = "numpy",
    source: str = "checkpoint",
) -> ActionMap:
    """Build the map a checkpoint dict describes (see :func:`load_action_map` for the options)."""
    from models.learned._base import LearnedActionMap

    name = payload["map"]
    saved_robot = payload["robot"]
    if robot is not None and robot != saved_robot:
        raise CheckpointError(
            f"{source} holds a {name!r} map for robot {saved_robot!r}, not for robot {robot!r}; "
            f"train one on {robot!r} demonstrations"
        )
    map_cls = ACTION_MAPS.get(name)
    config = dict(payload["config"])
    if overrides:
        allowed = getattr(map_cls, "runtime_fields", frozenset())
        if not issubclass(map_cls, LearnedActionMap):  # engineered maps have no weights to disagree with
            allowed = frozenset(f.name for f in dataclasses.fields(map_cls.config_class))
        refused = sorted(set(overrides) - set(allowed))
        if refused:
            raise CheckpointError(
                f"{source}: {refused} cannot change without retraining a {name!r} map; "
                f"fields that can: {sorted(allowed) or '(none)'}"
            )
        config.update(overrides)
    config = coerce_config(map_cls.config_class, config, name)
    if issubclass(map_cls, LearnedActionMap):
        if payload.get("normalisation") is None:
            raise CheckpointError(f"{source} has no normalisation for learned map {name!r}")
        action_map = map_cls.from_trained(
            saved_robot, config, payload["weights"], payload["normalisation"], backend=backend
        )
        action_map.trained = bool(payload.get("trained", True))
    else:
        action_map = map_cls(saved_robot, config)
    if action_map.state_dim != payload["state_dim"]:
        raise CheckpointError(
            f"{source} was saved for a {payload['state_dim']}-joint arm, but {name!r} on robot "
            f"{saved_robot!r} has {action_map.state_dim} joints"
        )
    return action_map


def load_action_map(
    path: str | Path,
    *,
    robot: str | None = None,
    overrides: dict[str, Any] | None = None,
    backend: str = "numpy",
) -> ActionMap:
    """A ready action map from a checkpoint file.

    Args:
        path: The checkpoint.
        robot: If given, the robot the map must be for; a checkpoint for another robot is an error.
        overrides: Config fields to change at load time. Learned maps accept only fields that need
            no retraining (``n_modes`` of ``pca`` and ``dpc``, DPC's ``flip_cosine``); engineered
            maps accept any field.
        backend: "numpy" (default) or "torch" run-time evaluation of learned maps.
    """
    return action_map_from_payload(
        read_checkpoint(path), robot=robot, overrides=overrides, backend=backend, source=str(path)
    )
