"""Demonstration files: what ``teleop-study demos`` writes and ``teleop-study train`` reads.

Format (version 1), one directory per demonstration set::

    DIR/manifest.json
    DIR/episode_0000.npz
    DIR/episode_0001.npz
    ...

``manifest.json`` holds ``{"format": "teleop-study-demos", "version": 1, "task", "robot",
"joint_names", "tick_rate_hz", "source" ("scripted_expert" | "browser"), "episodes": [{"file",
"seed", "success", "n_ticks"}, ...]}``.

Each ``episode_XXXX.npz`` holds, for T ticks:

* ``t``: time since episode start in [s], shape (T,);
* ``q``: arm joint positions in [rad], shape (T, n);
* ``qdot``: commanded joint velocities in [rad/s], shape (T, n) — the x-dot of the (x, x-dot) tuples
  that maps are trained on;
* ``gripper``: gripper command in [0, 1], shape (T,);
* ``ee_pos``: end-effector position in [m], shape (T, 3).

Only the commanded (not measured) velocities are stored as ``qdot``: that is what an action map
must reproduce, and it is exactly the Euler increment between consecutive ``q`` targets.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from server.kernel.errors import DemonstrationError

FORMAT = "teleop-study-demos"
VERSION = 1
EPISODE_KEYS = ("t", "q", "qdot", "gripper", "ee_pos")


@dataclass
class Episode:
    """One demonstration episode; arrays as described in the module docstring."""

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    gripper: np.ndarray
    ee_pos: np.ndarray
    seed: int = 0
    success: bool = False

    @property
    def n_ticks(self) -> int:
        return int(self.q.shape[0])


@dataclass
class DemoSet:
    """A loaded demonstration directory."""

    task: str
    robot: str
    joint_names: list[str]
    tick_rate_hz: float
    source: str
    episodes: list[Episode] = field(default_factory=list)

    def stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All (q, qdot) tuples and each tuple's episode index: shapes (N, n), (N, n), (N,)."""
        if not self.episodes:
            raise DemonstrationError("demonstration set has no episodes")
        q = np.concatenate([e.q for e in self.episodes])
        qdot = np.concatenate([e.qdot for e in self.episodes])
        index = np.concatenate([np.full(e.n_ticks, i) for i, e in enumerate(self.episodes)])
        return q, qdot, index


def save_demos(
    out_dir: str | Path,
    episodes: list[Episode],
    *,
    task: str,
    robot: str,
    joint_names: list[str],
    tick_rate_hz: float,
    source: str = "scripted_expert",
) -> Path:
    """Write ``episodes`` to ``out_dir`` (created if missing) and return the manifest path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, ep in enumerate(episodes):
        name = f"episode_{i:04d}.npz"
        np.savez_compressed(out / name, **{k: getattr(ep, k) for k in EPISODE_KEYS})
        entries.append({"file": name, "seed": int(ep.seed), "success": bool(ep.success), "n_ticks": ep.n_ticks})
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "task": task,
        "robot": robot,
        "joint_names": list(joint_names),
        "tick_rate_hz": float(tick_rate_hz),
        "source": source,
        "episodes": entries,
    }
    path = out / "manifest.json"
    path.write_text(json.dumps(manifest, indent=2))
    return path


def load_demos(directory: str | Path, *, successful_only: bool = False) -> DemoSet:
    """Read a demonstration directory; a missing or malformed file raises DemonstrationError."""
    root = Path(directory)
    path = root / "manifest.json"
    if not path.is_file():
        raise DemonstrationError(f"{root} is not a demonstration directory: {path} is missing")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DemonstrationError(f"{path} is not valid JSON: {exc}") from exc
    if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise DemonstrationError(
            f"{path} is not a {FORMAT} version {VERSION} manifest "
            f"(format={manifest.get('format')!r}, version={manifest.get('version')!r})"
        )
    demo = DemoSet(
        task=manifest["task"],
        robot=manifest["robot"],
        joint_names=list(manifest["joint_names"]),
        tick_rate_hz=float(manifest["tick_rate_hz"]),
        source=manifest.get("source", "scripted_expert"),
    )
    n = len(demo.joint_names)
    for entry in manifest["episodes"]:
        if successful_only and not entry.get("success", False):
            continue
        file = root / entry["file"]
        try:
            with np.load(file) as arrays:
                data = {k: arrays[k] for k in EPISODE_KEYS}
        except (OSError, KeyError, ValueError) as exc:
            raise DemonstrationError(f"cannot read episode {file}: {exc}") from exc
        if data["q"].ndim != 2 or data["q"].shape[1] != n or data["qdot"].shape != data["q"].shape:
            raise DemonstrationError(
                f"episode {file} has q {data['q'].shape} and qdot {data['qdot'].shape}; "
                f"expected (T, {n}) for both"
            )
        demo.episodes.append(Episode(**data, seed=int(entry.get("seed", 0)), success=bool(entry.get("success", False))))
    return demo
