"""Measurement helpers for the live path: duration percentiles and the machine's load.

Shared by the realtime pilot (:mod:`server.pilot.realtime`, whose report gives input → pose
latencies) and the benchmarks (:mod:`server.bench`), so that neither imports the other: both sit
above the live floor.
"""

from __future__ import annotations

import os

import numpy as np


def percentiles(values_s: list[float] | np.ndarray) -> dict[str, float]:
    """Count, p50/p95/p99, mean and max in [ms] of durations given in [s]."""
    values = np.asarray(values_s, dtype=float) * 1000.0
    if values.size == 0:
        return {"n": 0}
    return {
        "n": int(values.size),
        "p50_ms": round(float(np.percentile(values, 50)), 3),
        "p95_ms": round(float(np.percentile(values, 95)), 3),
        "p99_ms": round(float(np.percentile(values, 99)), 3),
        "mean_ms": round(float(values.mean()), 3),
        "max_ms": round(float(values.max()), 3),
    }


def load_average() -> float | None:
    """The 1-minute load average, or None where the platform has none."""
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def process_cpu_s(pid: int) -> float | None:
    """CPU time (user + system, all threads) that process ``pid`` has used, in [s]; None if the
    process is gone or the platform has no ``/proc``.

    CPU time depends far less on what else the machine runs than missed ticks do, which makes it
    the steadier figure of what a session costs.
    """
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            fields = stat.read().rsplit(b")", 1)[1].split()
    except OSError:
        return None
    # After the command name: state is field 3 of stat(5), utime 14 and stime 15.
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def thread_cpu_s() -> dict[str, float]:
    """CPU time [s] that each live thread of this process has used, by thread name (threads of
    one name summed). Where a process's time goes, for the benchmarks."""
    import threading
    import time

    out: dict[str, float] = {}
    for thread in threading.enumerate():
        if thread.ident is None:
            continue
        try:
            seconds = time.clock_gettime(time.pthread_getcpuclockid(thread.ident))
        except (AttributeError, OSError):  # no per-thread clocks here, or the thread just ended
            continue
        out[thread.name] = out.get(thread.name, 0.0) + seconds
    return out
