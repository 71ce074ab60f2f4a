"""Running the batch work on a Ray cluster (issue 13): ``--ray ADDRESS`` / ``TELEOP_RAY_ADDRESS``.

``pilot``, ``screen``, ``train --seeds K`` and ``train-recipes`` split their work into independent
units (trials of the participants, trials of the screen, seeds, demonstration sets and maps) and
hand them to a :class:`concurrent.futures.Executor` (:mod:`server.kernel.fanout`). Without
``--ray`` that is this machine (in process, or ``--jobs`` processes); with it,
:class:`server.cluster.executor.RayExecutor` runs each unit as a Ray task. This process (the CLI,
the driver) still does every database write and writes every file the local run writes.

Ray is an optional extra (``pip install teleop-study[cluster]``): this package's ``__init__``
imports nothing of Ray; only :mod:`server.cluster.executor` does, and only when ``--ray`` is given.
Nothing in the core (``server.sim``, ``server.control``, ``models``, ``analysis``) imports this
package (``tests/test_architecture.py``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Callable, Iterator
from concurrent.futures import Executor

from server.kernel.errors import ConfigError

#: The environment variable that stands for ``--ray`` when the option is not given.
ENV_VAR = "TELEOP_RAY_ADDRESS"
#: The commands whose units fan out (``--ray`` is added to each by :func:`add_ray_option`).
FAN_OUT_COMMANDS = ("pilot", "screen", "train", "train-recipes")

NO_ADDRESS = "--ray needs an address: auto, local, HOST:PORT or ray://HOST:PORT"
RAY_HELP = (
    "run the independent units on the Ray cluster at ADDRESS: auto (the cluster this machine "
    "joined with `ray start`), local (a private one in this process), HOST:PORT (a head node) or "
    f"ray://HOST:PORT; default ${ENV_VAR}, else this machine"
)


def add_ray_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ray", default=None, metavar="ADDRESS", help=RAY_HELP)


def ray_address(args: argparse.Namespace) -> str | None:
    """The cluster the command should use: ``--ray``, else ``$TELEOP_RAY_ADDRESS``, else None."""
    if not hasattr(args, "ray"):
        return None
    address = args.ray if args.ray is not None else os.environ.get(ENV_VAR) or None
    if address is not None and not address.strip():
        raise ConfigError(NO_ADDRESS)
    return address


@contextlib.contextmanager
def executor_for(args: argparse.Namespace) -> Iterator[Executor | None]:
    """A :class:`~server.cluster.executor.RayExecutor` for the command's ``--ray`` address, shut
    down on leaving, or None (the command's own local executor) without one."""
    address = ray_address(args)
    if address is not None and getattr(args, "realtime", False):
        if args.ray is not None:
            raise ConfigError("--ray is for headless pilots: a --realtime pilot drives a running server")
        address = None  # $TELEOP_RAY_ADDRESS is for the batch work
    if address is None:
        yield None
        return
    try:
        from server.cluster.executor import RayExecutor
    except ImportError as exc:
        raise ConfigError(f"--ray needs the cluster extra (pip install 'teleop-study[cluster]'): {exc}") from None
    executor = RayExecutor(address)
    try:
        yield executor
    finally:
        executor.shutdown()


def sessions_on_cluster(address: str, namespace: str, key_of: Callable[[int], str]) -> Callable[[int], bool]:
    """For ``serve --ray``: join the cluster at ``address`` and return whether a participant's
    live session actor (named after ``key_of(participant id)``) still runs there in ``namespace``
    (what the start's sweep of abandoned attempts spares)."""
    try:
        from server.cluster.sessions import join_cluster, session_exists
    except ImportError as exc:
        raise ConfigError(f"--ray needs the cluster extra (pip install 'teleop-study[cluster]'): {exc}") from None

    join_cluster(address)
    return lambda participant_id: session_exists(key_of(participant_id), namespace)


__all__ = ["ENV_VAR", "FAN_OUT_COMMANDS", "add_ray_option", "executor_for", "ray_address", "sessions_on_cluster"]
