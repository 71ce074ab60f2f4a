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
