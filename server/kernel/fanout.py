"""Fanning independent units of batch work out: the one executor interface of the project.

The batch commands (``pilot``, ``screen``, ``train --seeds K``, ``train-recipes``) split their work
into independent units (participants, seeds, maps) and hand each to a
:class:`concurrent.futures.Executor`: ``submit(fn, *args)`` returns a
:class:`concurrent.futures.Future`. The implementations:

* :class:`InProcess`: each call runs at submit time, here (one job, no worker start-up);
* :func:`local_executor` with ``jobs > 1``: a pool of spawned processes, one core each;
* :class:`server.cluster.executor.RayExecutor`: Ray tasks on a cluster (``--ray ADDRESS``).

The callers never ask which one they got: the same calls in the same order give the same results.
:func:`width` says how many units the executor runs at once, for callers that keep a window of
work in flight (the pilot's participants).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from server.kernel.errors import ConfigError

#: A unit of work: a module-level function (picklable by reference) and its arguments.
Call = tuple[Callable[..., Any], ...]


class InProcess(concurrent.futures.Executor):
    """One job: run each call here, at submit time (no worker start-up)."""

    def submit(self, fn, /, *args, **kwargs) -> concurrent.futures.Future:
        future: concurrent.futures.Future = concurrent.futures.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller through the future
            future.set_exception(exc)
        return future


def local_executor(jobs: int = 1) -> concurrent.futures.Executor:
    """``jobs`` worker processes on this machine (``1``: in this process)."""
    if not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"jobs must be an integer >= 1, got {jobs!r}")
    if jobs == 1:
        return InProcess()
    # spawn: a fresh interpreter per worker (no copied torch or MuJoCo state, deterministic).
    return concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))


@contextlib.contextmanager
def executor_or_local(executor: concurrent.futures.Executor | None, jobs: int = 1) -> Iterator[concurrent.futures.Executor]:
    """``executor`` as it is (its owner shuts it down), or a :func:`local_executor` of ``jobs``
    that is shut down on leaving."""
    if executor is not None:
        yield executor
        return
    with local_executor(jobs) as pool:
        yield pool


def width(executor: concurrent.futures.Executor) -> int:
    """How many units ``executor`` runs at once (1 for :class:`InProcess`)."""
    return int(getattr(executor, "width", None) or getattr(executor, "_max_workers", None) or 1)


def run_all(executor: concurrent.futures.Executor, calls: Iterable[Call], label: str, progress: bool) -> list[Any]:
    """Submit every call, wait for all, and return their results in the order of ``calls``; with
    ``progress``, a progress bar on stderr. The first failure is raised (the others still finish)."""
    from tqdm import tqdm

    futures = [executor.submit(*call) for call in calls]
    index = {future: i for i, future in enumerate(futures)}
    results: list[Any] = [None] * len(futures)
    with tqdm(total=len(futures), desc=label, unit="job", disable=not progress, file=sys.stderr, leave=True) as bar:
        for future in concurrent.futures.as_completed(futures):
            results[index[future]] = future.result()
            bar.update(1)
    return results


__all__ = ["Call", "InProcess", "executor_or_local", "local_executor", "run_all", "width"]
