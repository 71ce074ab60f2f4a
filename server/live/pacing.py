"""The simulation thread's pacing record: the session-wide counters and one attempt's summary.

The pacing itself (the tick schedule, catching up, skipping ahead) is
:class:`server.live.ticker.SessionTicker`; this module keeps what it counts.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any


@dataclass
class TimingStats:
    """The simulation thread's pacing record since :meth:`LiveSession.start` (or the last reset)."""

    ticks: int = 0
    missed: int = 0
    skipped: int = 0
    active_wall_s: float = 0.0
    segment_start: float | None = None
    tick_total_s: float = 0.0
    tick_max_s: float = 0.0
    lateness_max_s: float = 0.0
    tick_samples: list[float] = field(default_factory=list)
    keep_samples: bool = False

    def reset(self, now: float) -> None:
        self.ticks = self.missed = self.skipped = 0
        self.active_wall_s = 0.0
        self.segment_start = None
        self.tick_total_s = self.tick_max_s = self.lateness_max_s = 0.0
        self.tick_samples = []

    def wall_s(self, now: float) -> float:
        """Wall time spent ticking (idle spells excluded), in [s]."""
        current = 0.0 if self.segment_start is None else now - self.segment_start
        return self.active_wall_s + current

    def real_time_factor(self, tick_s: float, now: float) -> float:
        """Simulated time over wall time while ticking (1.0 when on schedule)."""
        wall = self.wall_s(now)
        return self.ticks * tick_s / wall if wall > 0 else math.nan


def attempt_timing(
    timing: TimingStats,
    start: tuple[int, int, int, float],
    *,
    duration_s: float,
    rate_hz: float,
    latencies_s: list[float],
    missed_at_s: list[float],
) -> dict[str, Any]:
    """The pacing record of an attempt that just ended (see :attr:`~server.live.trial.TrialResult.timing`).

    Args:
        timing: The session's counters now.
        start: The counters (ticks, missed, skipped) and ``perf_counter`` when the attempt started.
        duration_s: The attempt's trial time in [s].
        rate_hz: The tick rate in [Hz].
        latencies_s: Input-to-pose latencies of the attempt, in [s].
        missed_at_s: Trial times [s] of its ticks that missed their deadline.
    """
    ticks, missed, skipped, started = start
    wall = time.perf_counter() - started
    return {
        "ticks": timing.ticks - ticks,
        "missed_ticks": timing.missed - missed,
        "skipped_ticks": timing.skipped - skipped,
        "wall_s": round(wall, 4),
        "real_time_factor": round(duration_s / wall, 4) if wall > 0 else None,
        "rate_hz": rate_hz,
        "input_to_pose_ms": [round(1000.0 * x, 3) for x in latencies_s],
        "missed_at_s": list(missed_at_s),
    }
