"""The ``teleop-study`` console command.

Each feature area contributes its subcommands from a module with a ``register(subparsers)``
function; :data:`COMMAND_MODULES` lists them. A :class:`~server.kernel.errors.TeleopStudyError` becomes a
one-line ``error: ...`` on stderr and exit status 2; anything else is a bug and keeps its traceback.
The batch commands (:data:`server.cluster.FAN_OUT_COMMANDS`) also take ``--ray ADDRESS``: their
``args.executor`` is then a Ray executor (:mod:`server.cluster`), else None (their local one).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from server import __version__, cluster
from server.kernel.errors import TeleopStudyError

COMMAND_MODULES = (
    "server.commands.sim",
    "server.commands.serve",
    "server.commands.pilot",
    "server.commands.reproduce",
    "server.commands.live",
    "server.commands.study",
    "models.commands",
    "analysis.commands",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="teleop-study",
        description="Run user studies of teleoperation action maps: simulate, collect, train, analyse.",
    )
    parser.add_argument("--version", action="version", version=f"teleop-study {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    for name in cluster.FAN_OUT_COMMANDS:
        cluster.add_ray_option(subparsers.choices[name])
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with cluster.executor_for(args) as executor:
            args.executor = executor
            result = args.func(args)
    except TeleopStudyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
