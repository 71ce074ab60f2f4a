"""Deliveries of one session in the order they were made, on an executor shared by many sessions.

A session hands on tick chunks during a trial and its result at the end. On a shared pool two of
them could run at once and the result could be stored before the last chunk, or a chunk after an
interrupted attempt was closed. :class:`SerialLane` keeps them in order without a thread per session.

:func:`delivery_pool` is the executor they run on: its threads run at a lower priority than the
simulation threads (on Linux), so that storing a second of ticks (encoding it, the database's
commit) waits for the ticks that are due rather than the other way round. A delivery may wait a
few milliseconds; a tick that waits misses its deadline.
"""

from __future__ import annotations

import collections
import logging
import os
import sys
import threading
from collections.abc import Callable
from concurrent.futures import Executor, ThreadPoolExecutor

log = logging.getLogger(__name__)

#: How much nicer than the process a delivery thread runs (Linux ``nice`` steps: 10 gives it about
#: a tenth of a normal thread's share of a busy core, and all of an idle one).
DELIVERY_NICENESS = 10


def lower_thread_priority(niceness: int = DELIVERY_NICENESS) -> bool:
    """Make the calling thread ``niceness`` steps nicer than it is (Linux only: there a thread id
    names one thread; elsewhere the call would renice the whole process). True if it did."""
    if not sys.platform.startswith("linux"):
        return False
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + niceness))
    except OSError:  # pragma: no cover - a sandbox that forbids it: run at the normal priority
        return False
    return True


def delivery_pool(max_workers: int = 1) -> ThreadPoolExecutor:
    """The executor that sessions' deliveries run on: threads named ``live-results``, each at a
    lower priority (:func:`lower_thread_priority`)."""
    return ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="live-results",
                              initializer=lower_thread_priority)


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
