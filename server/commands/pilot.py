"""Simulated-participant subcommands: ``pilot`` and ``screen``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from server.kernel.errors import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "pilot",
        help="run a whole protocol with simulated participants",
        description=(
            "Create a study from PROTOCOL and run N simulated participants through it with the same "
            "study logic and storage as real participants: allocation, consent, practice, trials, "
            "surveys (synthesized from each trial's outcome, see server/pilot/surveys.py, and marked "
            "simulated in exports) and completion. Headless and faster than real time, or with "
            "--realtime all N at once against a running server (teleop-study serve on the same "
            "--db), over the browser's own path: the participant pages' form posts, the scene "
            "viewer's and the input's websockets. A realtime run also reports the load: missed "
            "tick deadlines, real-time factor and input-to-pose latency (see server/pilot/realtime.py)."
        ),
    )
    p.add_argument("protocol", help="protocol YAML file")
    p.add_argument("--participants", type=int, required=True, help="number of simulated participants")
    p.add_argument("--seed", type=int, required=True, help="study seed (allocation, scenes, participants)")
    p.add_argument("--db", required=True, help="database URL (sqlite:///FILE or postgresql://...)")
    p.add_argument("--name", default=None, help="study name (default: <protocol>-pilot-<seed>)")
    p.add_argument("--checkpoint-dir", default=None, help="where relative checkpoint paths resolve")
    p.add_argument("--realtime", action="store_true",
                   help="drive a running server in real time, all participants at once, and measure its load")
    p.add_argument("--url", default=None,
                   help="with --realtime: the server's address (default: the settings' base URL, http://127.0.0.1:8000)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_pilot)

    p = subparsers.add_parser(
        "bench-pilot",
        help="benchmark: concurrent simulated participants against a served study",
        description=(
            "For each participant count: start `teleop-study serve` in its own process on a fresh "
            "SQLite database, run `pilot --realtime` of PROTOCOL with that many simulated "
            "participants at once, and report missed tick deadlines, real-time factor and "
            "input-to-pose latency (at the server and at the client). Prints JSON."
        ),
    )
    p.add_argument("--protocol", default=None, help="protocol YAML (default the demo study's)")
    p.add_argument("--participants", type=int, nargs="+", default=[4], help="participant counts to run (default 4)")
    p.add_argument("--seed", type=int, default=0, help="study seed (default 0)")
    from server.commands.live import add_cluster_bench_options

    add_cluster_bench_options(p)
    p.set_defaults(func=cmd_bench_pilot)

    p = subparsers.add_parser(
        "screen",
        help="screen a map with simulated participants against cartesian_ms",
        description=(
            "Run simulated participants (a seeded user model that probes the map the way a person "
            "learns what the stick does) on one task with the given map and with cartesian_ms, "
            "same scene and participant seeds, and report success rate and time for both."
        ),
    )
    p.add_argument("checkpoint", help="a map checkpoint file, or the name of an engineered map")
    p.add_argument("--task", required=True, help="registered task name")
    p.add_argument("--participants", type=int, default=5, help="number of simulated participants (default 5)")
    p.add_argument("--robot", default=None, help="robot, for a map given by name (default: the task's)")
    p.add_argument("--seed", type=int, default=0, help="first scene and participant seed (default 0)")
    p.add_argument("--time-limit", type=float, default=None, help="trial time limit in s (default: the task's)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_screen)


def _load_map(spec: str, robot: str | None, task: str):
    from models import action_map_names, make_action_map
    from server.sim.tasks import get_task

    path = Path(spec)
    if path.is_file():
        from models import load_action_map

        return load_action_map(path)
    if spec in action_map_names():
        return make_action_map(spec, robot or get_task(task).default_robot)
    raise ConfigError(
        f"{spec!r} is neither a checkpoint file nor a registered map; maps: {', '.join(action_map_names())}"
    )


def cmd_screen(args: argparse.Namespace) -> int:
    import sys

    from server.control.screen import screen_map
    from server.sim.tasks import get_task

    get_task(args.task)  # unknown task -> clear error before any work
    if args.participants < 1:
        raise ConfigError(f"--participants must be at least 1, got {args.participants}")
    action_map = _load_map(args.checkpoint, args.robot, args.task)
    report = screen_map(
        action_map,
        task=args.task,
        participants=args.participants,
        seed=args.seed,
        time_limit_s=args.time_limit,
        executor=getattr(args, "executor", None),
        progress=not args.json and sys.stderr.isatty(),
    )
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"screening {report['map']} on {report['task']} ({report['robot']}), {args.participants} participants")
    for name, summary in ((report["map"], report["map_result"]), (report["baseline"], report["baseline_result"])):
        print(
            f"  {name:<14} success {summary['success_rate']:.0%} ± {summary['success_std']:.2f}"
            f"  mean time {summary['mean_time_s']:.1f} s  mode switches {summary['mean_mode_switches']:.1f}"
            f"  resets {summary['mean_resets']:.1f}"
        )
    return 0


def cmd_pilot(args: argparse.Namespace) -> int:
    import sys

    from server.core.config import get_settings
    from server.pilot.pilot import run_pilot

    if args.participants < 1:
        raise ConfigError(f"--participants must be at least 1, got {args.participants}")
    if args.url is not None and not args.realtime:
        raise ConfigError("--url is for --realtime runs (a headless pilot needs no server)")
    settings = get_settings(database_url=args.db, checkpoint_dir=args.checkpoint_dir, public_base_url=args.url)
    log = None if args.json else (lambda line: print(line, file=sys.stderr))
    if args.realtime:
        return _realtime(args, settings, log)
    report = run_pilot(args.protocol, **_run_options(args, settings, log), executor=getattr(args, "executor", None))
    payload = _summary(report, report.success_by_condition())
    if args.json:
        print(json.dumps(payload))
    else:
        print(
            f"study {report.study_id} {report.study_name!r}: {len(report.participants)} simulated participants, "
            f"{report.trials} trials, {report.simulated_s:.0f} s simulated in {report.wall_s:.0f} s"
        )
        for condition, rate in payload["success_by_condition"].items():
            print(f"  {condition:<24} success {rate:.0%}")
    return 0


def _run_options(args: argparse.Namespace, settings, log) -> dict:
    """The options both pilots take from the command line."""
    return {"participants": args.participants, "seed": args.seed, "db_url": args.db,
            "checkpoint_dir": settings.checkpoint_dir, "study_name": args.name, "log": log}


def _summary(report, success_by_condition: dict[str, float]) -> dict:
    """The JSON summary both pilots print: the study, its participants and the success rates."""
    return {"study_id": report.study_id, "participants": len(report.participants),
            "success_by_condition": success_by_condition}


def _realtime(args: argparse.Namespace, settings, log) -> int:
    from server.pilot.realtime import run_realtime_pilot

    report = run_realtime_pilot(args.protocol, server_url=settings.base_url, **_run_options(args, settings, log))
    payload = _summary(report, report.success_by_condition) | {"load": report.load}
    if args.json:
        print(json.dumps(payload))
        return 0
    load = report.load
    print(f"study {report.study_id} {report.study_name!r}: {len(report.participants)} simulated participants "
          f"at once against {settings.base_url}, {load['trials']} trials in {load['wall_s']:.0f} s")
    for condition, rate in payload["success_by_condition"].items():
        print(f"  {condition:<24} success {rate:.0%}")
    rtf = load["real_time_factor"] or {}
    print(f"  ticks {load['ticks']}, missed deadlines {load['missed_ticks']} ({load['missed_fraction']}), "
          f"skipped {load['skipped_ticks']}, real-time factor min {rtf.get('min')} median {rtf.get('median')}")
    for where in ("server", "client"):
        figures = load[f"input_to_pose_{where}"]
        if figures.get("n"):
            print(f"  input to pose at the {where}: p50 {figures['p50_ms']} ms, p95 {figures['p95_ms']} ms, "
                  f"p99 {figures['p99_ms']} ms over {figures['n']} moves from rest")
    return 0


def cmd_bench_pilot(args: argparse.Namespace) -> int:
    import sys

    from server.core.config import get_settings
    from server.bench.pilot import benchmark

    protocol = args.protocol or get_settings().demo_protocol
    if min(args.participants) < 1:
        raise ConfigError(f"--participants must all be at least 1, got {args.participants}")
    if args.cluster_address is not None:
        from server.bench.cluster import pilot

        result = pilot(protocol, args.participants, address=args.cluster_address, ray_nodes=args.ray_nodes,
                       slots_per_node=args.slots_per_node, seed=args.seed, worker_niceness=args.worker_niceness,
                       log=lambda line: print(line if isinstance(line, str) else json.dumps(line), file=sys.stderr))
        print(json.dumps(result, indent=2, default=str))
        return 0
    runs = []
    for n in args.participants:
        runs.append(benchmark(protocol, participants=n, seed=args.seed,
                              log=lambda line: print(line, file=sys.stderr)))
        print(json.dumps(runs[-1]), file=sys.stderr)
    print(json.dumps(runs, indent=2))
    return 0
