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


def miss_bursts(times_by_session: dict[str, list[float]], *, start: float, gap_s: float = 0.1) -> dict:
    """How the missed ticks of concurrent sessions fall in time: alone, or in *bursts* that many
    sessions share (a machine whose cores ran out for a moment).

    Args:
        times_by_session: Each session's wall-clock times [s] of its missed ticks.
        start: The wall-clock time [s] the reported offsets count from (the measured window's start).
        gap_s: Misses closer than this (of any session) belong to one burst, in [s].

    Returns ``missed`` (all of them), ``in_shared_bursts`` (those in a burst that a quarter of the
    sessions or more missed in, at least two) and ``bursts``: the five bursts with the most misses,
    each with ``at_s`` (offset of its first miss), ``span_s``, ``sessions`` and ``missed``.
    """
    events = sorted((t, key) for key, times in times_by_session.items() for t in times)
    groups: list[list[tuple[float, str]]] = []
    for event in events:
        if groups and event[0] - groups[-1][-1][0] < gap_s:
            groups[-1].append(event)
        else:
            groups.append([event])
    shared_at = max(2, -(-len(times_by_session) // 4))
    bursts = [{"at_s": round(g[0][0] - start, 3), "span_s": round(g[-1][0] - g[0][0], 3),
               "sessions": len({key for _, key in g}), "missed": len(g)} for g in groups]
    return {
        "missed": len(events),
        "in_shared_bursts": sum(b["missed"] for b in bursts if b["sessions"] >= shared_at),
        "bursts": sorted(bursts, key=lambda b: -b["missed"])[:5],
    }
