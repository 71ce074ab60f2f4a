"""Deliveries of one session in the order they were made, on an executor shared by many sessions.

A session hands on tick chunks during a trial and its result at the end. On a shared pool two of
them could run at once and the result could be stored before the last chunk, or a chunk after an
interrupted attempt was closed. :class:`SerialLane` keeps them in order without a thread per session.

:func:`delivery_pool` is the executor they run on. Its threads keep the process's priority: they
share the interpreter's lock with the threads that tick (in a session's process) or relay input
(in the web server), and a delivery thread made nicer would, when the machine is busy, be
descheduled while it holds the lock and stall them (measured no better with 16 sessions).
"""

from __future__ import annotations

import collections
import logging
import threading
from collections.abc import Callable
from concurrent.futures import Executor, ThreadPoolExecutor

log = logging.getLogger(__name__)


def delivery_pool(max_workers: int = 1) -> ThreadPoolExecutor:
    """The executor that sessions' deliveries run on (threads named ``live-results``, which the
    benchmarks report as the results threads)."""
    return ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="live-results")


class SerialLane:
    """Runs submitted calls one after another, in submission order, on ``executor``.

    A call's exception is not raised anywhere (each call reports its own failures to the
    participant); it is logged, and the next call runs.
    """

    def __init__(self, executor: Executor) -> None:
        self._executor = executor
        self._queue: collections.deque[Callable[[], None]] = collections.deque()
        self._lock = threading.Lock()
        self._draining = False

    def submit(self, call: Callable[[], None]) -> None:
        with self._lock:
            self._queue.append(call)
            if self._draining:
                return
            self._draining = True
        try:
            self._executor.submit(self._drain)
        except RuntimeError:  # the executor has shut down: run here rather than lose it
            self._drain()

    def _drain(self) -> None:
        while True:
            with self._lock:
                if not self._queue:
                    self._draining = False
                    return
                call = self._queue.popleft()
            try:
                call()
            except Exception:  # noqa: BLE001 - the lane goes on (see the class docstring)
                log.exception("a delivery failed; the next one runs")
