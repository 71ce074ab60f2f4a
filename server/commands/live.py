"""Live-teleoperation benchmark subcommands: ``bench-stream``, ``bench-sessions``, ``bench-latency``,
``bench-browser``.

They run the real server (app factory, uvicorn, live sessions in their own processes, the viewer
proxy) against simulated browsers in a separate process; see :mod:`server.bench.live`. They are
measurements, not tests: the figures depend on the machine and on what else it is running, so each
result records the load average.
"""

from __future__ import annotations

import argparse
import json


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bench-stream",
        help="time one frame of pose streaming, per-geom handles against instanced batches",
        description=(
            "Stream a task scene whose arm moves every frame through viser, once with one handle per "
            "geom (the naive design) and once with the instanced batches the server uses, and print "
            "the per-frame cost on the simulation thread (p50/p95/p99/mean in ms). Target: at most "
            "0.5 ms a frame for the batches."
        ),
    )
    p.add_argument("--task", default="pick_place", help="registered task name (default pick_place)")
    p.add_argument("--frames", type=int, default=1000, help="frames to time per design (default 1000)")
    p.set_defaults(func=cmd_stream)

    p = subparsers.add_parser(
        "bench-sessions",
        help="count concurrent live sessions that hold 100 Hz",
        description=(
            "Start the web server on a temporary database, enrol N participants and drive all of them "
            "at once from simulated browsers (a viewer through the proxy and a 30 Hz input stream "
            "each). Over the measured window, report each session's real-time factor and missed-tick "
            "fraction; a session holds 100 Hz at a real-time factor of 1.00 +/- 0.01 with under 0.1% "
            "missed ticks. With several --sessions values, runs each in turn."
        ),
    )
    p.add_argument("--sessions", type=int, nargs="+", default=[8], help="session counts to try (default 8)")
    p.add_argument("--seconds", type=float, default=20.0, help="measured window in s (default 20)")
    p.add_argument("--warmup", type=float, default=4.0, help="warm-up before measuring in s (default 4)")
    p.add_argument("--task", default="pick_place", help="registered task name (default pick_place)")
    p.add_argument("--per-session", action="store_true", help="include every session's figures")
    p.add_argument("--per-process", type=int, nargs="+", default=None, metavar="K",
                   help="sessions one simulation process hosts (TELEOP_LIVE_SESSIONS_PER_PROCESS; default the "
                   "setting's); several values run each session count with each, in turn, for comparison")
    add_realtime_option(p)
    add_cluster_bench_options(p)
    p.add_argument("--probes", type=int, default=40,
                   help="with --ray: input -> pose probes per session count, under the others' load (default 40)")
    p.set_defaults(func=cmd_sessions)

    p = subparsers.add_parser(
        "bench-latency",
        help="time input message -> pose update on loopback (p50/p95/p99)",
        description=(
            "Start the web server and one simulated participant; move the stick from rest at random "
            "moments and time the pose update each move causes: at the server (message received -> "
            "pose frame pushed to viser and flushed) and at the client (message sent -> frame "
            "received through the proxy). Target: p95 below 30 ms at the server."
        ),
    )
    p.add_argument("--probes", type=int, default=100, help="moves to time (default 100)")
    p.add_argument("--load-sessions", type=int, default=0, help="other participants driving at the same time")
    p.add_argument("--task", default="pick_place", help="registered task name (default pick_place)")
    add_realtime_option(p)
    p.set_defaults(func=cmd_latency)

    p = subparsers.add_parser(
        "bench-browser",
        help="input rate and viewer frame rate of a trial page in headless Chromium",
        description=(
            "Start the web server and open one participant's trial page in headless Debian Chromium "
            "(/usr/bin/chromium) with the scene visible; start the trial, sweep the simulated stick and "
            "count, in one window, the input messages reaching the server and the frames the viewer "
            "draws. Targets at 1280x800: input >= 25 Hz, viewer >= 10 frames/s. --viewer same-origin "
            "serves the viewer from the page's own origin (one renderer process), for comparison."
        ),
    )
    p.add_argument("--viewport", nargs="+", default=["1280x800"], choices=["1280x800", "900x600"],
                   help="window sizes to try (default 1280x800)")
    p.add_argument("--viewer", nargs="+", default=["own-site"], choices=["own-site", "same-origin"],
                   help="where the viewer is served from (default own-site)")
    p.add_argument("--seconds", type=float, default=10.0, help="measured window in s (default 10)")
    p.add_argument("--warmup", type=float, default=3.0, help="warm-up before measuring in s (default 3)")
    p.add_argument("--task", default="pick_place", help="registered task name (default pick_place)")
    p.set_defaults(func=cmd_browser)


def add_realtime_option(p: argparse.ArgumentParser) -> None:
    """``--realtime-priority`` of ``bench-sessions`` and ``bench-latency``."""
    p.add_argument("--realtime-priority", type=int, nargs="+", default=None, metavar="P",
                   help="SCHED_FIFO priority of the sessions' simulation threads, 0 for the normal policy "
                   "(TELEOP_LIVE_REALTIME_PRIORITY; default the setting's); several values run each in turn")


def _priorities(args: argparse.Namespace) -> list[int]:
    from server.core.config import Settings

    priorities = args.realtime_priority or [Settings().live_realtime_priority]
    bad = [p for p in priorities if not 0 <= p <= 99]
    if bad:
        raise SystemExit(f"--realtime-priority must be 0-99, got {bad[0]}")
    return priorities


def add_cluster_bench_options(p: argparse.ArgumentParser) -> None:
    """``--ray``, ``--ray-nodes``, ``--slots-per-node`` and ``--worker-niceness`` of ``bench-sessions``
    and ``bench-pilot`` (:mod:`server.bench.cluster`; its ``DEFAULT_SLOTS_PER_NODE`` is the 4 here,
    not imported so that the CLI starts without the benchmarks)."""
    # Not ``args.ray``: that one makes the CLI hand the command a Ray executor (server.cluster).
    p.add_argument("--ray", dest="cluster_address", metavar="ADDRESS", default=None,
                   help="also run the live sessions as Ray actors, after the same counts in processes, and "
                   "compare: localN (N nodes on this machine, started for the run and stopped after; e.g. "
                   "local2), auto or HOST:PORT (a running cluster)")
    p.add_argument("--ray-nodes", type=int, nargs="+", default=None, metavar="N",
                   help="with --ray localN: a local cluster of each node count in turn (e.g. 1 2)")
    p.add_argument("--slots-per-node", type=int, default=4, metavar="K",
                   help="with --ray localN: the session_slots (and one CPU) each local node declares (default 4)")
    p.add_argument("--worker-niceness", type=int, default=0, metavar="NICE",
                   help="with --ray localN: the nice value of the nodes' worker processes, the session actors "
                   "(RAY_worker_niceness; default 0, as the web server; Ray's own default is 15)")


def cmd_stream(args: argparse.Namespace) -> int:
    from server.bench.live import stream_cost

    print(json.dumps(stream_cost(task=args.task, frames=args.frames), indent=2))
    return 0


def cmd_sessions(args: argparse.Namespace) -> int:
    if args.cluster_address is not None:
        from server.bench.cluster import sessions

        result = sessions(args.sessions, address=args.cluster_address, ray_nodes=args.ray_nodes,
                          slots_per_node=args.slots_per_node, seconds=args.seconds, warmup_s=args.warmup,
                          probes=args.probes, task=args.task, worker_niceness=args.worker_niceness,
                          log=lambda row: print(json.dumps(row), flush=True))
        if not args.per_session:
            for entry in result["series"]:
                for run in entry["runs"]:
                    run["concurrency"].pop("per_session", None)
        print(json.dumps(result, indent=2, default=str), flush=True)
        return 0
    from server.bench.live import concurrency
    from server.core.config import Settings

    per_process = args.per_process or [Settings().live_sessions_per_process]
    priorities = _priorities(args)
    for n in args.sessions:
        for k in per_process:
            for priority in priorities:
                result = concurrency(n, seconds=args.seconds, warmup_s=args.warmup, task=args.task, per_process=k,
                                     realtime_priority=priority)
                if not args.per_session:
                    result.pop("per_session")
                print(json.dumps(result, indent=2), flush=True)
    return 0


def cmd_latency(args: argparse.Namespace) -> int:
    from server.bench.live import latency

    for priority in _priorities(args):
        print(json.dumps(latency(probes=args.probes, load_sessions=args.load_sessions, task=args.task,
                                 realtime_priority=priority), indent=2), flush=True)
    return 0


def cmd_browser(args: argparse.Namespace) -> int:
    from server.bench.browser import trial_page_rates

    for viewer in args.viewer:
        for viewport in args.viewport:
            result = trial_page_rates(viewport=viewport, viewer=viewer, seconds=args.seconds,
                                      warmup_s=args.warmup, task=args.task)
            print(json.dumps(result), flush=True)
    return 0
