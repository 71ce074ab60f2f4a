"""Ray tasks behind :class:`concurrent.futures.Executor`, the batch commands' executor interface
(:mod:`server.kernel.fanout`).

Every ``submit(fn, *args)`` becomes one Ray task asking for one CPU, and its
:class:`concurrent.futures.Future` follows the task's ``ObjectRef``. The call and its result travel
pickled as one bytes object each, as to a process pool: Ray's own zero-copy transport would hand
numpy arrays over read-only, which MuJoCo's bindings (and any unit that writes into an array it
was given) refuse. Functions travel by reference (module and name), so every node runs the same
version of this project (and of Ray). A task that loses its node is retried elsewhere by Ray (its
default ``max_retries``): every unit is a pure function of its arguments, so a retry gives the same
result.
"""

from __future__ import annotations

import concurrent.futures
import logging
import pickle
from typing import Any

import ray

from server.cluster import NO_ADDRESS
from server.kernel.errors import ConfigError

#: The address that starts a private cluster in this process (stopped on shutdown); ``auto``, the
#: cluster this machine joined with ``ray start``, is Ray's own.
LOCAL = "local"


class RayExecutor(concurrent.futures.Executor):
    """Ray tasks on the cluster at ``address`` (``auto``, ``local``, ``HOST:PORT`` of a head's GCS,
    or ``ray://HOST:PORT`` of a Ray client server).

    Connects on construction; :meth:`shutdown` disconnects (and stops a ``local`` cluster). When
    this process is already connected (e.g. a test's cluster), that connection is used and left open.
    """

    def __init__(self, address: str, *, cpus_per_task: float = 1.0) -> None:
        address = address.strip()
        if not address:
            raise ConfigError(NO_ADDRESS)
        self.address = address
        self._task = ray.remote(num_cpus=cpus_per_task)(_run_pickled)
        self._connected_here = not ray.is_initialized()
        if self._connected_here:
            connect(address)
        self.width = max(1, int(ray.cluster_resources().get("CPU", 1) // cpus_per_task))

    def submit(self, fn, /, *args, **kwargs) -> concurrent.futures.Future:
        outcome: concurrent.futures.Future = concurrent.futures.Future()
        pickled = self._task.remote(ray.cloudpickle.dumps((fn, args, kwargs))).future()

        def unpickle(done: concurrent.futures.Future) -> None:
            try:
                failed, value = pickle.loads(done.result())
            except BaseException as exc:  # noqa: BLE001 - Ray's own failure (a lost node past its retries)
                outcome.set_exception(exc)
                return
            (outcome.set_exception if failed else outcome.set_result)(value)

        pickled.add_done_callback(unpickle)
        return outcome

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if self._connected_here and ray.is_initialized():
            ray.shutdown()
        self._connected_here = False


def _run_pickled(call: bytes) -> bytes:
    """The task: unpickle ``(fn, args, kwargs)``, call it, and pickle ``(failed, result or the
    exception it raised)``, so that the caller sees the unit's own exception, as from a process
    pool (a :class:`~server.kernel.errors.ConfigError` stays a one-line CLI error)."""
    fn, args, kwargs = pickle.loads(call)
    try:
        return ray.cloudpickle.dumps((False, fn(*args, **kwargs)))
    except Exception as exc:  # noqa: BLE001 - handed to the caller through its future
        return ray.cloudpickle.dumps((True, exc))


def connect(address: str) -> None:
    """Join the cluster at ``address`` (``local`` starts a private one in this process).

    Raises:
        ConfigError: It cannot be reached.
    """
    if not address:
        raise ConfigError(NO_ADDRESS)
    if address not in (LOCAL, "auto"):
        _check_reachable(address)
    options: dict[str, Any] = {"logging_level": logging.WARNING, "log_to_driver": True}
    try:
        if address == LOCAL:
            ray.init(include_dashboard=False, **options)
        else:
            ray.init(address=address, **options)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise ConfigError(f"cannot join the Ray cluster at {address!r}: {exc}") from None


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail at once, naming the address, when nothing listens at ``HOST:PORT`` (Ray itself would
    retry for minutes)."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"a Ray address is auto, local, HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ConfigError(
            f"nothing answers at the Ray address {address!r} ({exc.strerror or exc}); "
            "is the head node started (`ray start --head`)?"
        ) from None


__all__ = ["LOCAL", "RayExecutor", "connect"]
