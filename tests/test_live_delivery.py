"""A session's deliveries (tick chunks, then its result) keep their order on a shared pool."""

from __future__ import annotations

import random
import threading
import time
from concurrent.futures import ThreadPoolExecutor

from server.live.delivery import SerialLane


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
