"""Wall-clock pacing of a fixed-rate tick loop: the one scheduler of the project.

A live session's ticker (:meth:`server.live.ticker.SessionTicker._run`) and the paced
phase of the control-loop benchmark (:mod:`server.bench.control`) both tick under it, so the
benchmark measures the schedule a session keeps.

The schedule has a deadline per tick, ``tick_s`` apart. A tick that finishes by its deadline sleeps
until then. A tick that finishes after it is *missed*; the next tick starts at once, so the loop
catches up on the schedule, unless it is ``max_catch_up`` or more ticks behind: then it skips the
deadlines it cannot meet without a burst and counts them as *skipped*. The simulated clock so
keeps to the wall clock, losing time only when skipping.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple


class TickPace(NamedTuple):
    """How one tick kept its deadline.

    Attributes:
        missed: Whether the tick finished after its deadline.
        skipped: Deadlines skipped after it (0 unless it was ``max_catch_up`` or more ticks late).
    """

    missed: bool
    skipped: int


class TickScheduler:
    """Deadlines ``tick_s`` apart on ``clock``, with bounded catch-up.

    Args:
        tick_s: Tick period in [s].
        max_catch_up: Ticks behind the schedule from which it skips ahead instead of catching up.
        clock: Monotonic wall clock in [s] (``time.perf_counter`` by default).
        sleep: Sleeps for a duration in [s] (``time.sleep`` by default).

    Use: :meth:`restart` when ticking begins (and after an idle spell), then tick and call
    :meth:`finish` with the time the tick finished; it sleeps until the next tick is due.
    """

    def __init__(
        self,
        tick_s: float,
        *,
        max_catch_up: int,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.tick_s = tick_s
        self.max_catch_up = max_catch_up
        self._clock = clock
        self._sleep = sleep
        #: When the current tick is due to have finished, in [s] on ``clock``.
        self.next_deadline = clock() + tick_s

    def restart(self, now: float | None = None) -> None:
        """Start the schedule afresh at ``now`` (default: the clock's time); the first tick is due
        one period later."""
        self.next_deadline = (self._clock() if now is None else now) + self.tick_s

    @property
    def slot_start(self) -> float:
        """When the current tick was due to start, in [s] on ``clock``."""
        return self.next_deadline - self.tick_s

    def finish(self, finished: float) -> TickPace:
        """Close the current tick, which finished at ``finished`` [s]: sleep until its deadline if
        it is early, skip ahead if it is too late to catch up, and move to the next deadline."""
        tick_s = self.tick_s
        skipped = 0
        missed = finished > self.next_deadline
        if missed:
            behind = int((finished - self.next_deadline) / tick_s)
            if behind >= self.max_catch_up:
                # Too far behind to catch up without a burst: skip ahead, count the lost ticks.
                skipped = behind
                self.next_deadline += behind * tick_s
        else:
            remaining = self.next_deadline - self._clock()
            if remaining > 0:
                self._sleep(remaining)
        self.next_deadline += tick_s
        return TickPace(missed, skipped)
