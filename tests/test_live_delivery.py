"""A session's deliveries (tick chunks, then its result) keep their order on a shared pool."""

from __future__ import annotations

import os
import random
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from server.live.delivery import DELIVERY_NICENESS, SerialLane, delivery_pool


def test_a_lane_runs_its_calls_in_order_on_a_pool_of_many_threads():
    done: list[int] = []
    finished = threading.Event()
    delays = random.Random(3).choices([0.0, 0.002, 0.005], k=40)
    with ThreadPoolExecutor(max_workers=4) as pool:
        lane = SerialLane(pool)
        for i, delay in enumerate(delays):

            def call(i=i, delay=delay) -> None:
                time.sleep(delay)  # an earlier, slower call must still finish first
                done.append(i)
                if i == len(delays) - 1:
                    finished.set()

            lane.submit(call)
        assert finished.wait(10)
    assert done == list(range(len(delays)))


def test_a_failing_call_does_not_stop_the_lane_and_is_logged(caplog):
    done: list[str] = []
    with ThreadPoolExecutor(max_workers=2) as pool:
        lane = SerialLane(pool)
        lane.submit(lambda: (_ for _ in ()).throw(RuntimeError("storage failed")))
        lane.submit(lambda: done.append("next"))
    assert done == ["next"]
    assert any(r.exc_info and "storage failed" in str(r.exc_info[1]) for r in caplog.records)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread priorities are Linux's")
def test_deliveries_run_at_a_lower_priority_than_the_threads_that_tick():
    own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    with delivery_pool() as pool:
        theirs = pool.submit(lambda: (threading.current_thread().name,
                                      os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))).result()
    assert theirs[0].startswith("live-results")
    assert theirs[1] == min(19, own + DELIVERY_NICENESS)
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == own  # this thread unchanged
