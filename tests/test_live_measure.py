"""The CPU-time readings the live benchmarks report (per process and per thread)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

from server.bench.live import _roles, _thread_role
from server.live.measure import miss_bursts, process_cpu_s, thread_cpu_s


def _spin(n: int = 300_000) -> int:
    return sum(i * i for i in range(n))


def test_a_process_s_cpu_time_grows_as_it_computes_and_is_none_once_it_is_gone():
    before = process_cpu_s(os.getpid())
    _spin()
    assert process_cpu_s(os.getpid()) > before
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert process_cpu_s(child.pid) is None


def test_each_thread_s_cpu_time_is_reported_under_its_name():
    spun, done = threading.Event(), threading.Event()
    busy = threading.Thread(target=lambda: (_spin(), spun.set(), done.wait()), name="live-busy")
    busy.start()
    try:
        assert spun.wait(60)
        assert thread_cpu_s()["live-busy"] > 0
    finally:
        done.set()
        busy.join()
    assert "MainThread" in thread_cpu_s() and "live-busy" not in thread_cpu_s()


def test_thread_names_map_to_what_the_threads_do():
    assert _thread_role("live-abcdefgh", "abcdefgh-1234") == "simulation"
    assert _thread_role("Thread-1 (<lambda>)") == "viser event loop"
    assert _thread_role("live-results_0") == "results"
    assert _thread_role("live-pipe") == "session pipes"  # the web server's reader of a host's pipe
    assert _thread_role("live-ticker") == "simulation"  # a ticker that several sessions share
    assert _roles({"live-results_0": 1.0, "live-results_1": 0.5, "MainThread": 0.25}) == {
        "results": 1.5, "MainThread": 0.25}


def test_missed_ticks_that_many_sessions_share_are_told_from_lone_ones():
    start = 1000.0
    times = {f"s{i}": [] for i in range(8)}
    for i in range(6):  # six of eight sessions miss within 60 ms of each other, 2 s into the window
        times[f"s{i}"] += [1002.0 + 0.01 * i, 1002.05]
    times["s7"] += [1005.0, 1009.0]  # one session alone, twice
    times["s6"] += [1005.5]
    report = miss_bursts(times, start=start)
    assert report["missed"] == 15
    assert report["in_shared_bursts"] == 12
    top = report["bursts"][0]
    assert top == {"at_s": 2.0, "span_s": 0.05, "sessions": 6, "missed": 12}
    assert [b["missed"] for b in report["bursts"]] == [12, 1, 1, 1]
    assert miss_bursts({"a": [], "b": []}, start=start) == {"missed": 0, "in_shared_bursts": 0, "bursts": []}
