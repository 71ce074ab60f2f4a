"""The checkpoints on the server that a condition could name, with the figures of their manifest.

The study builder lists, for a condition on a learned map, every checkpoint under the checkpoint
directory (``TELEOP_CHECKPOINT_DIR``, default the shipped ``models/checkpoints``) made for that map
and robot. Files the directory's ``manifest.json`` describes (``teleop-study train-recipes`` writes
it) come with their training loss, held-out error, verify verdict and screened success; any other
``.pt`` file is read for its map and robot and listed without figures.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.kernel.errors import TeleopStudyError

#: Files listed at most (a directory of thousands of checkpoints is cut, not walked in a request).
MAX_FILES = 500


@dataclass(frozen=True)
class CheckpointInfo:
    """One checkpoint file and what is known about it.

    Attributes:
        file: Path relative to the checkpoint directory (what ``checkpoint:`` names).
        map: The action map it holds.
        robot: The robot it was trained for.
        task: The task of its demonstrations, when the manifest says.
        train_loss: Training loss, in the map's own normalised units.
        val_loss: Held-out (validation) loss, same units.
        val_relative_error: Held-out Σ‖q̇ - q̂̇‖²/Σ‖q̇‖² (dimensionless).
        verify_passed: Whether every property its design claims passed ``verify``.
        verify_failed: The claimed properties that failed.
        screen_success: Simulated participants' success rate in [0, 1] in the screen.
        screen_trials: Trials of that screen.
        in_manifest: Whether the figures come from the manifest.
    """

    file: str
    map: str
    robot: str
    task: str | None = None
    train_loss: float | None = None
    val_loss: float | None = None
    val_relative_error: float | None = None
    verify_passed: bool | None = None
    verify_failed: tuple[str, ...] = ()
    screen_success: float | None = None
    screen_trials: int | None = None
    in_manifest: bool = False


def catalog(checkpoint_dir: Path) -> list[CheckpointInfo]:
    """Every checkpoint under ``checkpoint_dir`` (manifest entries first, then other readable files)."""
    root = Path(checkpoint_dir)
    entries = {entry["file"]: _from_manifest(entry) for entry in _manifest_entries(root)}
    found = list(entries.values())
    for path in sorted(root.rglob("*.pt"))[:MAX_FILES]:
        relative = path.relative_to(root).as_posix()
        if relative not in entries:
            info = _from_file(path, relative)
            if info is not None:
                found.append(info)
    return [info for info in found if (root / info.file).is_file()]


def fitting(checkpoints: list[CheckpointInfo], map_name: str, robot: str) -> list[CheckpointInfo]:
    """The checkpoints of ``map_name`` trained for ``robot``."""
    return [info for info in checkpoints if info.map == map_name and info.robot == robot]


def _manifest_entries(root: Path) -> list[dict[str, Any]]:
    from models.recipes import read_manifest

    try:
        return list(read_manifest(root).get("checkpoints", []))
    except (TeleopStudyError, ValueError):  # no manifest, or not one of ours: files are still listed
        return []


def _from_manifest(entry: dict[str, Any]) -> CheckpointInfo:
    screen = entry.get("screen") or {}
    verify = entry.get("verify") or {}
    failed = tuple(name for name, check in verify.items() if check.get("claimed") and check.get("status") != "PASS")
    return CheckpointInfo(
        file=entry["file"], map=entry["map"], robot=entry["robot"], task=entry.get("task"),
        train_loss=entry.get("train_loss"), val_loss=entry.get("val_loss"),
        val_relative_error=entry.get("val_relative_error"), verify_passed=entry.get("verify_passed"),
        verify_failed=failed, screen_success=screen.get("success_rate"), screen_trials=screen.get("trials"),
        in_manifest=True,
    )


def _from_file(path: Path, relative: str) -> CheckpointInfo | None:
    from models.checkpoint import read_checkpoint

    try:
        payload = read_checkpoint(path)
    except TeleopStudyError:
        return None
    return CheckpointInfo(file=relative, map=str(payload["map"]), robot=str(payload["robot"]), task=payload.get("task"))
