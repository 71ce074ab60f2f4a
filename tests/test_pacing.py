"""The tick scheduler (server.control.pacing) on a fake clock: sleep when early, catch up when
late, skip ahead from ``max_catch_up`` ticks behind."""

from __future__ import annotations

import pytest

from server.control.pacing import TickPace, TickScheduler


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += seconds


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


def scheduler(clock: FakeClock, max_catch_up: int = 5) -> TickScheduler:
    schedule = TickScheduler(0.01, max_catch_up=max_catch_up, clock=clock, sleep=clock.sleep)
    schedule.restart()
    return schedule


def test_an_early_tick_sleeps_until_its_deadline(clock):
    schedule = scheduler(clock)
    assert schedule.slot_start == pytest.approx(100.0)
    clock.now += 0.004  # the tick took 4 ms
    assert schedule.finish(clock.now) == TickPace(missed=False, skipped=0)
    assert clock.slept == [pytest.approx(0.006)]
    assert schedule.slot_start == pytest.approx(100.01)


def test_a_late_tick_is_missed_and_the_next_starts_at_once_to_catch_up(clock):
    schedule = scheduler(clock)
    clock.now += 0.025  # 1.5 ticks past its deadline
    assert schedule.finish(clock.now) == TickPace(missed=True, skipped=0)
    assert clock.slept == []
    # The schedule is kept: the next tick is due 10 ms after the missed one's deadline, already past.
    assert schedule.next_deadline == pytest.approx(100.02)


def test_from_max_catch_up_ticks_behind_it_skips_ahead_and_counts_the_lost_ticks(clock):
    schedule = scheduler(clock, max_catch_up=5)
    clock.now += 0.01 + 0.0605  # 6.05 ticks past the deadline
    assert schedule.finish(clock.now) == TickPace(missed=True, skipped=6)
    assert schedule.slot_start == pytest.approx(100.07)
    assert schedule.next_deadline > clock.now


def test_restart_after_idle_starts_the_schedule_afresh(clock):
    schedule = scheduler(clock)
    clock.now += 5.0
    schedule.restart()
    assert schedule.next_deadline == pytest.approx(105.01)
