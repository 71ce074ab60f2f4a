"""Simulation subcommands: ``tasks``, ``demos`` and ``bench``."""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from server.kernel.errors import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "tasks",
        help="list the registered tasks and robots",
        description="List the registered tasks (with default robot and time limit) and robots.",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=cmd_tasks)

    p = subparsers.add_parser(
        "demos",
        help="record scripted-expert demonstrations",
        description=(
            "Drive a task with the scripted expert (waypoints through differential IK, with seeded "
            "noise) and save the episodes in the demonstration format that `train` reads "
            "(DIR/manifest.json + DIR/episode_XXXX.npz; see server/sim/demos.py)."
        ),
    )
    p.add_argument("--task", required=True, help="registered task name")
    p.add_argument("--robot", default=None, help="registered robot name (default: the task's)")
    p.add_argument("--episodes", type=int, default=10, help="number of episodes (default 10)")
    p.add_argument("--seed", type=int, required=True, help="seed of the first episode; episode i uses seed+i")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--all", action="store_true", help="also keep failed episodes (flagged in the manifest)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_demos)

    p = subparsers.add_parser(
        "bench",
        help="benchmark the control loop against raw physics",
        description=(
            "Run the control loop headless on a task with a synthetic joystick, timing each tick "
            "and, interleaved in the same run, the same physics substeps alone on a copy of the "
            "scene. Prints tick_p50_us, tick_p99_us, physics_p50_us, real_time_factor and "
            "deadline_misses."
        ),
    )
    p.add_argument("--task", default="pick_place", help="registered task name (default pick_place)")
    p.add_argument("--robot", default=None, help="registered robot name (default: the task's)")
    p.add_argument("--map", dest="map_name", default="joint_ms", help="action map (default joint_ms)")
    p.add_argument("--seconds", type=float, default=10.0, help="simulated seconds to run (default 10)")
    p.add_argument("--rate", type=float, default=100.0, help="tick rate in Hz (default 100)")
    p.add_argument("--unpaced", action="store_true", help="run flat out instead of at the tick rate")
    p.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_bench)


def _emit(payload: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(payload))
    else:
        for key, value in payload.items():
            print(f"{key}: {value}")


def cmd_tasks(args: argparse.Namespace) -> int:
    from server.sim.robots import get_robot, robot_names
    from server.sim.tasks import get_task, task_names

    tasks = []
    for name in task_names():
        cls = get_task(name)
        tasks.append(
            {
                "name": name,
                "description": cls.description,
                "default_robot": cls.default_robot,
                "time_limit_s": cls.time_limit_s,
                "subtasks": list(cls.subtask_names),
                "outcomes": list(cls.outcomes),
            }
        )
    robots = []
    for name in robot_names():
        from server.sim.kinematics import robot_info

        info = robot_info(name)
        robots.append({"name": name, "joints": info.n_joints, "reach_m": get_robot(name).reach_m})
    if args.json:
        print(json.dumps({"tasks": tasks, "robots": robots}, indent=2))
        return 0
    print("tasks:")
    for t in tasks:
        print(f"  {t['name']:<16} robot={t['default_robot']:<10} limit={t['time_limit_s']:>5.0f} s  {t['description']}")
    print("robots:")
    for r in robots:
        print(f"  {r['name']:<16} joints={r['joints']}  reach={r['reach_m']} m")
    return 0


def cmd_demos(args: argparse.Namespace) -> int:
    from server.control.expert import run_expert_episode
    from server.sim.demos import save_demos
    from server.sim.scene import Scene

    if args.episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {args.episodes}")
    scene = Scene(args.task, args.robot)
    episodes, successes = [], 0
    for i in range(args.episodes):
        result = run_expert_episode(args.task, scene.robot_name, seed=args.seed + i, scene=scene)
        successes += int(result.success)
        if result.success or args.all:
            episodes.append(result.episode)
        if not args.json:
            print(f"episode {i + 1}/{args.episodes}: {result.end_reason}", file=sys.stderr)
    loop_rate = 1.0 / result.loop.tick_s
    save_demos(
        args.out,
        episodes,
        task=args.task,
        robot=scene.robot_name,
        joint_names=list(scene.robot.joint_names),
        tick_rate_hz=loop_rate,
    )
    _emit(
        {
            "task": args.task,
            "robot": scene.robot_name,
            "episodes": args.episodes,
            "successes": successes,
            "saved": len(episodes),
            "out": str(args.out),
        },
        args.json,
    )
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from server.bench.control import run_bench

    if args.seconds <= 0:
        raise ConfigError(f"--seconds must be positive, got {args.seconds}")
    result = run_bench(
        task=args.task,
        robot=args.robot,
        map_name=args.map_name,
        seconds=args.seconds,
        rate_hz=args.rate,
        paced=not args.unpaced,
        seed=args.seed,
    )
    _emit(result, args.json)
    return 0
