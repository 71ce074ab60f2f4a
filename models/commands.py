"""``teleop-study train`` and ``teleop-study verify``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from server.kernel.cli import add_command
from server.kernel.errors import ConfigError

TRAIN_EPILOG = """\
Hyper-parameters default to the thesis's for each map (see the map's config class, e.g.
models.learned.scl.SCLConfig); change one with --set FIELD=VALUE (VALUE is JSON, e.g.
--set hidden=[64,64] --set n_modes=1). The episodes are split into training and validation sets by
episode, seeds S .. S+K-1 are trained and the one with the lowest validation loss is kept.
Engineered maps (cartesian_ms, joint_ms) have nothing to learn; their config is saved as is.

examples:
  teleop-study train dpc --demos data/demos/pick_place --out maps/pick_place_dpc.pt
  teleop-study train scl --demos data/demos/pick_place --out scl.pt --epochs 200 --seeds 3
"""

VERIFY_EPILOG = """\
Checks zero drift, oddness, linearity, monotonicity in input scale, an empirical Lipschitz constant
in x, the rank and condition number of the stacked mode matrix (Theorem 5) and the reversal error of
an a / -a sequence against Theorem 7's bound, on held-out demonstration states (the training run's
validation episodes when DIR holds the same demonstrations) and states perturbed around them.
Exit status: 0 when every property the map's design claims holds, 1 when one is violated, 2 on an
error (bad file, wrong robot).
"""


def _parse_set(items: list[str] | None) -> dict[str, Any]:
    config: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set expects FIELD=VALUE, got {item!r}")
        try:
            config[key] = json.loads(raw)
        except json.JSONDecodeError:
            config[key] = raw
    return config


def _run_train(args: argparse.Namespace) -> int:
    from models.checkpoint import save_action_map
    from models.training import train_action_map
    from server.sim.demos import load_demos

    demos = load_demos(args.demos)
    config = _parse_set(args.set) or None
    show_progress = not args.json and sys.stderr.isatty()
    result = train_action_map(
        args.map,
        demos,
        config=config,
        seeds=args.seeds,
        seed=args.seed,
        val_fraction=args.val_fraction,
        epochs=args.epochs,
        progress=show_progress,
        executor=getattr(args, "executor", None),
    )
    out = save_action_map(result.action_map, args.out, task=demos.task, training=result.metadata())
    summary = {
        "map": result.map_name,
        "out": str(out),
        "bytes": out.stat().st_size,
        "robot": result.robot,
        "task": result.task,
        "state_dim": result.action_map.state_dim,
        "n_modes": result.action_map.n_modes,
        **result.metadata(),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    if result.best_seed is None:
        print(f"{args.map} is an engineered map: nothing to learn; saved its config to {out}")
        return 0
    seeds = ", ".join(
        f"{s.seed}: {s.val_loss if s.val_loss is not None else s.train_loss:.4g}" for s in result.seeds
    )
    print(f"trained {args.map} on {result.n_train_tuples} tuples ({len(result.train_episodes)} episodes), "
          f"validated on {result.n_val_tuples} ({len(result.val_episodes)} episodes) in {result.seconds:.1f} s")
    print(f"  {'validation' if result.val_episodes else 'training'} loss per seed: {seeds}")
    val = f"{result.val_loss:.4g}" if result.val_loss is not None else "n/a"
    print(f"  kept seed {result.best_seed}: training loss {result.train_loss:.4g}, validation loss {val}")
    if result.val_relative_error is not None:
        print(f"  held-out relative reconstruction error Σ‖q̇ - q̂̇‖²/Σ‖q̇‖²: {result.val_relative_error:.3f}")
    print(f"  speed at full deflection ≈ {result.action_map.normalisation.speed_scale:.3g} rad/s; "
          f"wrote {out} ({out.stat().st_size / 1024:.0f} KiB)")
    return 0


def _run_verify(args: argparse.Namespace) -> int:
    from models.checkpoint import action_map_from_payload, read_checkpoint
    from models.training import demo_hash
    from models.verify import verify_action_map
    from server.sim.demos import load_demos

    if args.states < 1:
        raise ConfigError(f"--states must be >= 1, got {args.states}")
    if args.reversal_steps is not None and args.reversal_steps < 1:
        raise ConfigError(f"--reversal-steps must be >= 1, got {args.reversal_steps}")
    payload = read_checkpoint(args.file)
    demos = load_demos(args.demos)
    action_map = action_map_from_payload(payload, robot=demos.robot, source=str(args.file))
    training = payload.get("training") or {}
    held_out = None
    if training.get("data_hash") == demo_hash(demos) and training.get("val_episodes"):
        held_out = list(training["val_episodes"])
    report = verify_action_map(
        action_map,
        demos,
        held_out_episodes=held_out,
        max_states=args.states,
        reversal_steps=args.reversal_steps,
        seed=args.seed,
        source=str(args.file),
    )
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(report.format())
    return 1 if report.failed else 0


RECIPES_EPILOG = """\
Follows models/checkpoints/recipes.yaml: records each demonstration set with the scripted expert,
trains each map (best seed by validation loss), verifies it on the held-out episodes, screens it
with simulated participants against cartesian_ms, and writes the checkpoints, states/ (the states
verify checked), manifest.json and README.md into OUT. Seeded throughout, one thread per job: a
rebuild gives the same weights (weights_sha256 in the manifest).

examples:
  teleop-study train-recipes                          # rebuild the shipped set in place
  teleop-study train-recipes --only pca_shelf.pt --out /tmp/check
"""


def _run_train_recipes(args: argparse.Namespace) -> int:
    from models.recipes import RECIPES_FILE, build

    recipes = args.recipes or RECIPES_FILE
    manifest = build(
        recipes,
        args.out,
        jobs=args.jobs,
        only=args.only,
        screen=not args.no_screen,
        progress=not args.json and sys.stderr.isatty(),
        work_dir=args.work,
        executor=getattr(args, "executor", None),
    )
    if args.json:
        print(json.dumps(manifest, indent=2))
        return 0
    failed = [e["file"] for e in manifest["checkpoints"] if not e["verify_passed"]]
    out = args.out or Path(recipes).parent
    print(f"built {len(manifest['checkpoints'])} checkpoints in {manifest['build']['wall_seconds'] / 60:.1f} min; "
          f"manifest: {Path(out) / 'manifest.json'}, table: {Path(out) / 'README.md'}")
    if failed:
        print(f"verify FAILED for: {', '.join(failed)}")
    return 1 if failed else 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``train``, ``train-recipes`` and ``verify`` to the ``teleop-study`` command."""
    from models.training import DEFAULT_SEEDS, DEFAULT_VAL_FRACTION

    train = add_command(
        subparsers,
        "train",
        _run_train,
        help="train an action map on demonstrations and write a checkpoint",
        description="Train an action map (pca, scl, dpc, noah, cae, ae_loss) on a demonstration "
        "directory and write one checkpoint file.",
        epilog=TRAIN_EPILOG,
        json_help="print a JSON summary instead of text (no progress bar)",
    )
    train.add_argument("map", metavar="MAP", help="registered action-map name, e.g. dpc")
    train.add_argument("--demos", required=True, type=Path, metavar="DIR", help="demonstration directory")
    train.add_argument("--out", required=True, type=Path, metavar="FILE", help="checkpoint file to write (.pt)")
    train.add_argument("--epochs", type=int, default=None, metavar="E", help="epochs per seed (default: the map's thesis value)")
    train.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, metavar="K", help=f"seeds to train, keeping the best (default {DEFAULT_SEEDS})")
    train.add_argument("--val-fraction", type=float, default=DEFAULT_VAL_FRACTION, metavar="F",
                       help=f"fraction of episodes held out for validation (default {DEFAULT_VAL_FRACTION})")
    train.add_argument("--seed", type=int, default=0, metavar="S", help="first seed; also seeds the episode split (default 0)")
    train.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a config field (JSON value); repeatable")

    recipes = add_command(
        subparsers,
        "train-recipes",
        _run_train_recipes,
        help="rebuild the shipped checkpoints from their recipes (make checkpoints)",
        description="Rebuild action-map checkpoints from a recipe file, from scratch, and write their manifest.",
        epilog=RECIPES_EPILOG,
        json_help="print the manifest as JSON",
    )
    recipes.add_argument("--recipes", type=Path, default=None, metavar="FILE",
                         help="recipe file (default: models/checkpoints/recipes.yaml of the package)")
    recipes.add_argument("--out", type=Path, default=None, metavar="DIR", help="output folder (default: the recipe file's)")
    recipes.add_argument("--jobs", type=int, default=2, metavar="N", help="worker processes, one core each (default 2)")
    recipes.add_argument("--only", nargs="+", default=None, metavar="FILE", help="rebuild just these checkpoints")
    recipes.add_argument("--work", type=Path, default=None, metavar="DIR",
                         help="keep the recorded demonstrations here (default: a temporary folder)")
    recipes.add_argument("--no-screen", action="store_true", help="skip the simulated-participant screen")

    verify = add_command(
        subparsers,
        "verify",
        _run_verify,
        help="check a map's claimed properties before deployment",
        description="Check an action-map checkpoint on held-out demonstration states.",
        epilog=VERIFY_EPILOG,
        json_help="print the report as JSON",
    )
    verify.add_argument("file", metavar="FILE", type=Path, help="action-map checkpoint")
    verify.add_argument("--demos", required=True, type=Path, metavar="DIR", help="demonstrations of the map's robot")
    verify.add_argument("--states", type=int, default=100, metavar="N", help="visited states to check, and as many perturbed (default 100)")
    verify.add_argument("--reversal-steps", type=int, default=None, metavar="T",
                        help="Euler steps per half of each reversal sequence (default: 0.5 s of ticks)")
    verify.add_argument("--seed", type=int, default=0, metavar="S", help="seed of perturbations and actions (default 0)")
