"""The recipes of the shipped action-map checkpoints, and the build that follows them.

``models/checkpoints/recipes.yaml`` lists, for every checkpoint a shipped protocol names, how it is
made: the demonstrations (task, robot, episodes, seed), the map and its config, the training
schedule (epochs, learning rate, batch size, seeds tried) and how it is checked. :func:`build`
(``teleop-study train-recipes``, ``make checkpoints``) follows them from scratch:

1. records each demonstration set with the scripted expert (:func:`server.control.expert.run_expert_episode`);
2. trains each map (:func:`models.training.train_action_map`: split by episode, best seed by
   validation loss) and saves it (:func:`models.checkpoint.save_action_map`);
3. runs ``verify`` on the training run's held-out episodes and stores the states it checked in
   ``states/<demos>.npz``, so a test can repeat the same checks on the shipped file without the
   demonstrations;
4. screens it with simulated participants against ``cartesian_ms`` (:func:`server.control.screen.screen_map`);
5. writes ``manifest.json`` (for code) and ``README.md`` (a table for people) beside the files.

Everything is seeded and training runs on one thread per job, so a rebuild gives the same weights
(``weights_sha256`` in the manifest; the files' own sha256 also covers their creation time).
Jobs run in separate processes (``jobs``), each on one core, or on a Ray cluster (``executor``).
"""

from __future__ import annotations

import concurrent.futures
import datetime
import hashlib
import json
import multiprocessing
import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from server.core.config import SHIPPED_CHECKPOINT_DIR
from server.kernel.errors import ConfigError, validation_problems
from server.kernel.fanout import executor_or_local, run_all, width

RECIPES_FILE = SHIPPED_CHECKPOINT_DIR / "recipes.yaml"
MANIFEST_FILE = "manifest.json"
README_FILE = "README.md"
STATES_DIR = "states"
FORMAT = "teleop-study-recipes"
MANIFEST_FORMAT = "teleop-study-checkpoint-manifest"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DemoRecipe(_Strict):
    """A demonstration set recorded by the scripted expert: episode i uses seed ``seed + i``."""

    task: str
    robot: str
    episodes: int = Field(ge=2, description="expert episodes recorded (failed ones are dropped)")
    seed: int = Field(ge=0)


class Schedule(_Strict):
    """A training schedule: config fields every map trained on it gets, and the seeds tried.

    ``thesis`` quotes what the thesis used; ``note`` says what was used instead and why.
    """

    epochs: int | None = Field(default=None, ge=1, description="epochs per seed")
    steps: int | None = Field(
        default=None, ge=1, description="gradient steps per seed instead of epochs: epochs = ceil(steps / batches per epoch)"
    )
    learning_rate: float | None = Field(default=None, gt=0)
    batch_size: int | None = Field(default=None, ge=1)
    seeds: int = Field(default=3, ge=1, description="seeds trained; the best by validation loss is kept")
    seed: int = Field(default=0, ge=0, description="first seed, and the seed of the episode split")
    val_fraction: float = Field(default=0.2, ge=0.0, lt=1.0)
    thesis: str = ""
    note: str = ""

    @model_validator(mode="after")
    def _one_length(self) -> Schedule:
        if self.epochs is not None and self.steps is not None:
            raise ValueError("give epochs or steps, not both")
        return self

    def config_fields(self, n_train_tuples: int, default_batch: int) -> dict[str, Any]:
        """The config fields this schedule sets, for a map trained on ``n_train_tuples``."""
        fields = {k: v for k in ("epochs", "learning_rate", "batch_size") if (v := getattr(self, k)) is not None}
        if self.steps is not None:
            batches = -(-n_train_tuples // (self.batch_size or default_batch))
            fields["epochs"] = max(1, -(-self.steps // max(1, batches)))
        return fields

    def describe(self) -> str:
        parts = [f"{self.steps} gradient steps per seed"] if self.steps else []
        parts += [f"{k} {v}" for k in ("epochs", "learning_rate", "batch_size") if (v := getattr(self, k)) is not None]
        return ", ".join(parts) or "the map's own defaults"


class CheckRecipe(_Strict):
    """How every checkpoint is checked: ``verify`` states and the simulated-participant screen."""

    verify_states: int = Field(default=50, ge=1)
    verify_seed: int = 0
    screen_participants: int = Field(default=3, ge=0, description="0 skips the screen")
    screen_seed: int = 0
    baseline: str = "cartesian_ms"


class CheckpointRecipe(_Strict):
    """One shipped checkpoint."""

    file: str = Field(pattern=r"^[a-z0-9_]+\.pt$")
    map: str
    demos: str = Field(description="a name under demonstrations")
    schedule: str = Field(description="a name under schedules")
    config: dict[str, Any] = Field(default_factory=dict)
    studies: list[str] = Field(default_factory=list, description="the protocols that use it")


class Recipes(_Strict):
    """The whole recipe file."""

    format: Literal["teleop-study-recipes"]
    format_version: Literal[1]
    demonstrations: dict[str, DemoRecipe]
    schedules: dict[str, Schedule]
    checks: CheckRecipe = CheckRecipe()
    checkpoints: list[CheckpointRecipe]

    @field_validator("checkpoints")
    @classmethod
    def _unique_files(cls, value: list[CheckpointRecipe]) -> list[CheckpointRecipe]:
        seen: set[str] = set()
        for item in value:
            if item.file in seen:
                raise ValueError(f"checkpoint {item.file!r} is listed twice")
            seen.add(item.file)
        return value

    @model_validator(mode="after")
    def _references(self) -> Recipes:
        from models import action_map_names
        from server.sim.robots import robot_names
        from server.sim.tasks import task_names

        for name, demo in self.demonstrations.items():
            if demo.task not in task_names():
                raise ValueError(f"demonstrations {name!r}: unknown task {demo.task!r}; tasks: {', '.join(task_names())}")
            if demo.robot not in robot_names():
                raise ValueError(f"demonstrations {name!r}: unknown robot {demo.robot!r}; robots: {', '.join(robot_names())}")
        for item in self.checkpoints:
            if item.map not in action_map_names():
                raise ValueError(f"{item.file}: unknown map {item.map!r}; maps: {', '.join(action_map_names())}")
            if item.demos not in self.demonstrations:
                raise ValueError(f"{item.file}: no demonstrations named {item.demos!r}; known: {', '.join(self.demonstrations)}")
            if item.schedule not in self.schedules:
                raise ValueError(f"{item.file}: no schedule named {item.schedule!r}; known: {', '.join(self.schedules)}")
        return self

    def get(self, file: str) -> CheckpointRecipe:
        for item in self.checkpoints:
            if item.file == file:
                return item
        raise ConfigError(f"no recipe for {file!r}; recipes: {', '.join(c.file for c in self.checkpoints)}")


def load_recipes(path: str | Path = RECIPES_FILE) -> Recipes:
    """The recipe file at ``path``; ConfigError naming the field when it is malformed."""
    file = Path(path)
    if not file.is_file():
        raise ConfigError(f"{file}: no such recipe file")
    try:
        raw = yaml.safe_load(file.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{file} is not valid YAML: {exc}") from None
    try:
        return Recipes.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(f"{file}: {validation_problems(exc)}") from None


def weights_sha256(payload: dict[str, Any]) -> str:
    """SHA-256 of what a checkpoint's map computes with: map, config, weights and normalisation
    (not its creation time or training seconds), so two builds of one recipe can be compared."""
    digest = hashlib.sha256()
    header = {k: payload.get(k) for k in ("map", "config", "robot", "task", "state_dim", "normalisation")}
    digest.update(json.dumps(header, sort_keys=True).encode())
    for name in sorted(payload["weights"]):
        tensor = payload["weights"][name]
        array = tensor.numpy() if hasattr(tensor, "numpy") else np.asarray(tensor)
        digest.update(name.encode())
        digest.update(str(array.dtype).encode() + str(array.shape).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# --- the jobs (each runs in its own process) ---------------------------------------------------


def _record_demos(name: str, recipe: DemoRecipe, work: Path) -> dict[str, Any]:
    from server.control.expert import run_expert_episode
    from server.sim.demos import save_demos
    from server.sim.scene import Scene

    started = time.perf_counter()
    scene = Scene(recipe.task, recipe.robot)
    episodes, seeds_failed = [], []
    result = None
    for i in range(recipe.episodes):
        result = run_expert_episode(recipe.task, recipe.robot, seed=recipe.seed + i, scene=scene)
        if result.success:
            episodes.append(result.episode)
        else:
            seeds_failed.append(recipe.seed + i)
    if len(episodes) < 2:
        raise ConfigError(f"demonstrations {name!r}: the expert succeeded in {len(episodes)} of {recipe.episodes} episodes")
    save_demos(
        work / name,
        episodes,
        task=recipe.task,
        robot=recipe.robot,
        joint_names=list(scene.robot.joint_names),
        tick_rate_hz=1.0 / result.loop.tick_s,
    )
    return {
        "name": name,
        "episodes_saved": len(episodes),
        "failed_seeds": seeds_failed,
        "ticks": int(sum(e.n_ticks for e in episodes)),
        "seconds": round(time.perf_counter() - started, 1),
    }


def _train_one(recipe: CheckpointRecipe, schedule: Schedule, checks: CheckRecipe, work: Path, out: Path) -> dict[str, Any]:
    from models.checkpoint import read_checkpoint, save_action_map
    from models.training import train_action_map
    from models.verify import verify_action_map
    from server.sim.demos import load_demos

    from models import ACTION_MAPS
    from models.training import split_episodes

    demos = load_demos(work / recipe.demos)
    map_cls = ACTION_MAPS.get(recipe.map)
    train_idx, _ = split_episodes(len(demos.episodes), schedule.val_fraction, schedule.seed)
    n_train = int(sum(demos.episodes[i].n_ticks for i in train_idx))
    default_batch = getattr(map_cls.config_class(), "batch_size", 256)
    config = {**recipe.config}
    if not getattr(map_cls, "closed_form", False):
        config = {**schedule.config_fields(n_train, default_batch), **recipe.config}
    result = train_action_map(
        recipe.map, demos, config=config, seeds=schedule.seeds, seed=schedule.seed, val_fraction=schedule.val_fraction
    )
    path = save_action_map(result.action_map, out / recipe.file, task=demos.task, training=result.metadata())
    payload = read_checkpoint(path)
    report = verify_action_map(
        result.action_map,
        demos,
        held_out_episodes=result.val_episodes or None,
        max_states=checks.verify_states,
        seed=checks.verify_seed,
        source=recipe.file,
    )
    epochs = payload["config"].get("epochs")
    return {
        "file": recipe.file,
        "map": recipe.map,
        "task": demos.task,
        "robot": demos.robot,
        "demos": recipe.demos,
        "schedule": recipe.schedule,
        "config": payload["config"],
        "epochs": None if getattr(map_cls, "closed_form", False) else epochs,
        "seeds_tried": [s.seed for s in result.seeds],
        "best_seed": result.best_seed,
        "train_loss": result.train_loss,
        "val_loss": result.val_loss,
        "val_relative_error": result.val_relative_error,
        "n_train_tuples": result.n_train_tuples,
        "n_val_tuples": result.n_val_tuples,
        "val_episodes": result.val_episodes,
        "train_seconds": round(result.seconds, 1),
        "bytes": path.stat().st_size,
        "sha256": file_sha256(path),
        "weights_sha256": weights_sha256(payload),
        "claims": sorted(result.action_map.claims),
        "verify": {c.name: {"status": c.status, "claimed": c.claimed, "summary": c.summary} for c in report.checks},
        "verify_passed": not report.failed,
        "_states": _verified_states(demos, result.val_episodes or None, checks.verify_states),
    }


def _verified_states(demos, held_out: list[int] | None, max_states: int) -> np.ndarray:
    """The visited states :func:`models.verify.verify_action_map` draws (same selection rule)."""
    episodes = list(range(len(demos.episodes))) if held_out is None else held_out
    q = np.concatenate([demos.episodes[i].q for i in episodes]).astype(np.float64)
    return q[np.unique(np.linspace(0, len(q) - 1, min(max_states, len(q))).round().astype(int))]


def _screen_one(file: str | None, task: str, robot: str, checks: CheckRecipe, out: Path) -> dict[str, Any]:
    from models import load_action_map, make_action_map
    from server.control.screen import screen_map

    action_map = make_action_map(checks.baseline, robot) if file is None else load_action_map(out / file)
    report = screen_map(
        action_map, task=task, participants=checks.screen_participants, seed=checks.screen_seed,
        baseline=checks.baseline, with_baseline=False,
    )
    summary = report["map_result"]
    return {
        "file": file,
        "task": task,
        "robot": robot,
        "success_rate": summary["success_rate"],
        "trials": summary["trials"],
        "mean_success_time_s": summary["mean_success_time_s"],
        "outcomes": summary["outcomes"],
    }


# --- the build -----------------------------------------------------------------------------------


def build(
    recipes_path: str | Path = RECIPES_FILE,
    out_dir: str | Path | None = None,
    *,
    jobs: int = 2,
    only: list[str] | None = None,
    screen: bool = True,
    progress: bool = False,
    work_dir: str | Path | None = None,
    executor: concurrent.futures.Executor | None = None,
) -> dict[str, Any]:
    """Rebuild the checkpoints of ``recipes_path`` into ``out_dir`` and write their manifest.

    Args:
        recipes_path: The recipe file.
        out_dir: Where the checkpoints, ``states/``, ``manifest.json`` and ``README.md`` go; default
            the recipe file's folder.
        jobs: Worker processes (each trains on one thread).
        only: Rebuild just these files (the manifest keeps the other entries as they were).
        screen: Run the simulated-participant screen.
        progress: Progress bars on stderr.
        work_dir: Where the demonstrations are recorded (default a temporary folder, removed after).
        executor: Where the jobs run (e.g. a Ray cluster, :mod:`server.cluster`); default
            :func:`server.kernel.fanout.local_executor` of ``jobs``. The jobs read and write
            ``work_dir`` and ``out_dir``, so its workers must see this machine's files.

    Returns:
        The manifest dict.
    """
    recipes_path = Path(recipes_path)
    recipes_hash = file_sha256(recipes_path)  # of what is built, even if the file changes meanwhile
    recipes = load_recipes(recipes_path)
    out = Path(out_dir) if out_dir is not None else recipes_path.parent
    if executor is None and jobs < 1:
        raise ConfigError(f"jobs must be >= 1, got {jobs}")
    selected = recipes.checkpoints if not only else [recipes.get(f) for f in only]
    out.mkdir(parents=True, exist_ok=True)
    (out / STATES_DIR).mkdir(exist_ok=True)
    temporary = work_dir is None
    work = Path(tempfile.mkdtemp(prefix="teleop-recipes-")) if temporary else Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    try:
        with executor_or_local(executor, jobs) as pool:
            jobs_used = width(pool)
            demo_names = sorted({c.demos for c in selected})
            demo_calls = [(_record_demos, n, recipes.demonstrations[n], work) for n in demo_names]
            demo_runs = run_all(pool, demo_calls, "demonstrations", progress)
            train_calls = [(_train_one, c, recipes.schedules[c.schedule], recipes.checks, work, out) for c in selected]
            entries = run_all(pool, train_calls, "train + verify", progress)
            screens: dict[str | None, dict] = {}
            baselines: dict[str, dict] = {}
            if screen and recipes.checks.screen_participants > 0:
                targets = [(e["file"], e["task"], e["robot"]) for e in entries]
                pairs = sorted({(e["task"], e["robot"]) for e in entries})
                calls = [(_screen_one, f, t, r, recipes.checks, out) for f, t, r in targets]
                calls += [(_screen_one, None, t, r, recipes.checks, out) for t, r in pairs]
                results = run_all(pool, calls, "screen", progress)
                for result in results:
                    if result["file"] is None:
                        baselines[f"{result['task']}/{result['robot']}"] = result
                    else:
                        screens[result["file"]] = result
    finally:
        if temporary:
            shutil.rmtree(work, ignore_errors=True)
    for entry in entries:
        states = entry.pop("_states")
        states_file = f"{STATES_DIR}/{Path(entry['file']).stem}.npz"
        np.savez_compressed(out / states_file, q=states)
        entry["verify_states_file"] = states_file
        found = screens.get(entry["file"])
        entry["screen"] = None if found is None else {k: found[k] for k in ("success_rate", "trials", "mean_success_time_s", "outcomes")}
    wall = time.perf_counter() - started
    previous = _read_manifest(out)
    rebuilt = {c.file for c in selected}
    listed = {c.file for c in recipes.checkpoints}
    kept = [e for e in previous.get("checkpoints", []) if only and e["file"] in listed - rebuilt]
    order = {c.file: i for i, c in enumerate(recipes.checkpoints)}
    all_entries = sorted(kept + entries, key=lambda e: order.get(e["file"], len(order)))
    manifest = {
        "format": MANIFEST_FORMAT,
        "format_version": 1,
        "recipes_sha256": recipes_hash,
        "built_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "build": {
            "command": "teleop-study train-recipes" + (f" --only {' '.join(only)}" if only else ""),
            "jobs": jobs_used,
            "wall_seconds": round(wall, 1),
            "machine": f"{platform.machine()}, {multiprocessing.cpu_count()} cores, Python {platform.python_version()}",
        },
        "checks": recipes.checks.model_dump(),
        "demonstrations": {
            name: run for name, run in {**previous.get("demonstrations", {}), **{d["name"]: d for d in demo_runs}}.items()
            if name in {e["demos"] for e in all_entries}
        },
        "baselines": {
            key: run for key, run in {**previous.get("baselines", {}), **baselines}.items()
            if key in {f"{e['task']}/{e['robot']}" for e in all_entries}
        },
        "checkpoints": all_entries,
    }
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    (out / README_FILE).write_text(manifest_markdown(manifest, recipes))
    return manifest


def _read_manifest(out: Path) -> dict[str, Any]:
    path = out / MANIFEST_FILE
    return json.loads(path.read_text()) if path.is_file() else {}


def read_manifest(directory: str | Path = SHIPPED_CHECKPOINT_DIR) -> dict[str, Any]:
    """The manifest of the checkpoints in ``directory``; ConfigError when there is none."""
    manifest = _read_manifest(Path(directory))
    if manifest.get("format") != MANIFEST_FORMAT:
        raise ConfigError(f"{Path(directory) / MANIFEST_FILE}: no checkpoint manifest; run `teleop-study train-recipes`")
    return manifest


def _fmt(value: float | None, digits: int = 3, unit: str = "") -> str:
    return "–" if value is None else f"{value:.{digits}g}{unit}"


def manifest_markdown(manifest: dict[str, Any], recipes: Recipes) -> str:
    """``README.md`` of the checkpoint folder: how the files were made and how they did."""
    lines = [
        "# Shipped action-map checkpoints",
        "",
        "Every checkpoint a shipped protocol names, made by `teleop-study train-recipes` (`make checkpoints`)",
        "from `recipes.yaml`: scripted-expert demonstrations, training (best seed by validation loss),",
        "`verify` on the held-out episodes and a screen with simulated participants against",
        f"`{recipes.checks.baseline}`. This file and `manifest.json` are written by that command; do not edit them.",
        "",
        f"Built {manifest['built_utc']} on {manifest['build']['machine']} with {manifest['build']['jobs']} jobs "
        f"in {manifest['build']['wall_seconds'] / 60:.1f} min.",
        "",
        "| file | map | task (robot) | demos (ticks) | epochs × seeds | best seed | val loss | val rel. error | verify | screen success | mean time | "
        f"{recipes.checks.baseline} success | mean time |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in manifest["checkpoints"]:
        demos = manifest["demonstrations"].get(e["demos"], {})
        base = manifest["baselines"].get(f"{e['task']}/{e['robot']}")
        screen = e.get("screen")
        epochs = "closed form" if e["epochs"] is None else f"{e['epochs']} × {len(e['seeds_tried'])}"
        claimed = [name for name, check in e["verify"].items() if check["claimed"]]
        verdict = ("pass: " if e["verify_passed"] else "FAIL: ") + ", ".join(
            n + ("" if e["verify"][n]["status"] == "PASS" else " ✗") for n in claimed
        )
        lines.append(
            f"| `{e['file']}` | {e['map']} | {e['task']} ({e['robot']}) | {demos.get('episodes_saved', '?')} ep. "
            f"({demos.get('ticks', '?')}) | {epochs} | {e['best_seed'] if e['best_seed'] is not None else '-'} | "
            f"{_fmt(e['val_loss'])} | {_fmt(e['val_relative_error'])} | {verdict} | "
            + (f"{screen['success_rate'] * screen['trials']:.0f}/{screen['trials']} | {_fmt(screen['mean_success_time_s'], 3, ' s')} | "
               if screen else "not run | | ")
            + (f"{base['success_rate'] * base['trials']:.0f}/{base['trials']} | {_fmt(base['mean_success_time_s'], 3, ' s')} |"
               if base else "not run | |")
        )
    lines += [
        "",
        "Losses are in each map's own normalised units (see `models/training.py`); the relative error",
        "Σ‖q̇ - q̂̇‖²/Σ‖q̇‖² on the validation ticks compares maps. `verify` lists the checks of the",
        "properties each map's design claims (✗ marks a violated one). Screen times are the mean over",
        "successful trials, with each task's own time limit.",
        "",
        "## Schedules",
        "",
    ]
    for name, schedule in recipes.schedules.items():
        lines.append(f"- **{name}**: {schedule.describe()}; {schedule.seeds} seed{'s' if schedule.seeds > 1 else ''} from {schedule.seed}, "
                     f"{schedule.val_fraction:g} of the episodes held out.")
        if schedule.thesis:
            lines.append(f"  Thesis: {schedule.thesis}")
        if schedule.note:
            lines.append(f"  Used here: {schedule.note}")
    lines.append("")
    return "\n".join(lines)


def entry_for(manifest: dict[str, Any], file: str) -> dict[str, Any]:
    for entry in manifest["checkpoints"]:
        if entry["file"] == file:
            return entry
    raise ConfigError(f"the manifest has no entry for {file!r}")


__all__ = [
    "CheckRecipe",
    "CheckpointRecipe",
    "DemoRecipe",
    "Recipes",
    "Schedule",
    "build",
    "entry_for",
    "file_sha256",
    "load_recipes",
    "manifest_markdown",
    "read_manifest",
    "weights_sha256",
]
