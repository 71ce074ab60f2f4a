"""The ticker: several sessions ticked back to back on one thread, each with its own pacing record."""

from __future__ import annotations

import contextlib
import os
import threading
import time
import zlib

import pytest

from server.live.session import LiveSession
from server.live.ticker import SHARED_NAME, SessionTicker, realtime_permitted
from server.live.trial import TickChunk, TrialSpec

SPEC = TrialSpec(key="t1", task="pick_place", map="cartesian_ms", time_limit_s=30.0, seed=3)


#: The flag a real-time ticker sets, so that a child it forks starts at the normal policy.
RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0)


def wait_for(predicate, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.01)


class Slow:
    """What a ticker needs of a session, with a tick that takes ``tick_cost_s`` of wall time."""

    def __init__(self, name: str, tick_cost_s: float, tick_s: float) -> None:
        self.session_id, self.tick_cost_s, self.tick_s = name, tick_cost_s, tick_s
        self.ticks = self.missed = self.skipped = 0
        self.due = True
        self.threads: set[str] = set()
        self.policies: set[int] = set()  # the ticking thread's scheduling policy

    def _due(self) -> bool:
        return self.due

    def _pause(self, now: float) -> None:
        pass

    def _paced_tick(self, slot_start: float, clock) -> float:
        self.threads.add(threading.current_thread().name)
        self.policies.add(os.sched_getscheduler(0) & ~RESET_ON_FORK)
        self.reset_on_fork = bool(os.sched_getscheduler(0) & RESET_ON_FORK)
        time.sleep(self.tick_cost_s)
        self.ticks += 1
        return clock()

    def _paced(self, *, missed: bool, skipped: int) -> None:
        self.missed += missed
        self.skipped += skipped


def test_one_thread_ticks_every_session_and_judges_each_against_the_round_s_deadline():
    tick_s = 0.05
    ticker = SessionTicker(tick_s, max_catch_up=100)
    # Together they overrun the period a little: the second misses every deadline, and the rounds
    # fall behind by a millisecond or two each, far less than the first one's slack.
    quick, late = Slow("quick", 0.002, tick_s), Slow("late", 0.049, tick_s)
    ticker.add(quick)
    ticker.add(late)
    try:
        wait_for(lambda: late.ticks >= 6)
    finally:
        ticker.stop()
    assert quick.threads == late.threads == {SHARED_NAME}
    # The quick one ticks first in every round, so it keeps its deadline; the late one never does.
    assert quick.missed == 0
    assert late.missed == late.ticks
    assert abs(quick.ticks - late.ticks) <= 1


def test_a_session_that_is_not_due_is_skipped_and_a_removed_one_is_not_ticked_again():
    tick_s = 0.01
    ticker = SessionTicker(tick_s, max_catch_up=5)
    a, b = Slow("a", 0.0, tick_s), Slow("b", 0.0, tick_s)
    b.due = False
    ticker.add(a)
    ticker.add(b)
    try:
        wait_for(lambda: a.ticks >= 5)
        assert b.ticks == 0
        ticker.remove(a)
        time.sleep(0.05)
        ticked = a.ticks
        time.sleep(0.1)
        assert a.ticks == ticked and len(ticker) == 1
    finally:
        ticker.stop()
    assert not ticker.alive


def test_a_ticker_refuses_a_session_of_another_rate():
    ticker = SessionTicker(0.01, max_catch_up=5)
    with pytest.raises(ValueError, match="ticks every 0.02 s"):
        ticker.add(Slow("other", 0.0, 0.02))


def test_one_session_a_round_hands_on_its_tick_chunk():
    ticker = SessionTicker(0.01, max_catch_up=5)
    assert ticker.take_flush() and not ticker.take_flush()


def same_phase_names(n: int, flush_ticks: int) -> list[str]:
    """``n`` session ids whose first chunks fall on the same tick (see the last test): only the
    one-a-round rule can then keep their chunks apart."""
    names, phase = [], None
    for i in range(10_000):
        name = f"same-{i}"
        if phase is None:
            phase = zlib.crc32(name.encode()) % flush_ticks
        if zlib.crc32(name.encode()) % flush_ticks == phase:
            names.append(name)
            if len(names) == n:
                return names
    raise AssertionError("no such names")


@contextlib.contextmanager
def trials_running(sessions: list[LiveSession], ticker: SessionTicker | None = None):
    """Each session started, loaded, connected and its trial running (started in one period);
    all stopped, and the ticker, on the way out."""
    try:
        for session in sessions:
            session.start()
            session.load(SPEC)
            session.connect()
        for session in sessions:
            session.start_trial()
        yield sessions
    finally:
        for session in sessions:
            session.stop()
        if ticker is not None:
            ticker.stop()


def test_live_sessions_share_a_ticker_and_hand_on_their_chunks_in_different_rounds():
    ticker = SessionTicker(0.01, max_catch_up=5)
    names = same_phase_names(2, 20)
    chunks: dict[str, list[tuple[int, int]]] = {name: [] for name in names}

    def collect(name: str):
        # Without an executor a chunk is handed on in the tick itself: in the ticker's round.
        return lambda chunk: chunks[name].append((chunk.seq, ticker.rounds))

    sessions = [LiveSession(name, stream=False, ticker=ticker, on_ticks=collect(name), flush_every_s=0.2)
                for name in names]
    with trials_running(sessions, ticker):
        wait_for(lambda: all(len(c) >= 3 for c in chunks.values()))
        assert all(s.alive for s in sessions)
        assert ticker.alive and ticker.name == SHARED_NAME
        assert all(s.timing.ticks > 40 for s in sessions)
        rounds = [round_ for name in names for _, round_ in chunks[name][:3]]
        assert len(set(rounds)) == len(rounds)  # never two in one round
        assert [seq for seq, _ in chunks[names[0]][:3]] == [0, 1, 2]
    assert not any(s.alive for s in sessions)


def test_a_session_without_a_ticker_ticks_on_a_thread_of_its_own():
    session = LiveSession("own-thread", stream=False)
    session.start()
    try:
        session.load(SPEC)
        session.connect()
        wait_for(lambda: session.timing.ticks > 10)
        assert session._ticker.name == "live-own-thre"
        assert session.alive
    finally:
        session.stop()
    assert not session.alive


def test_tick_chunks_are_not_held_back_for_long_by_the_one_a_round_rule():
    ticker = SessionTicker(0.01, max_catch_up=5)
    seen: list[TickChunk] = []
    names = same_phase_names(4, 10)
    sessions = [LiveSession(name, stream=False, ticker=ticker, flush_every_s=0.1,
                            on_ticks=seen.append if name == names[0] else (lambda chunk: None)) for name in names]
    with trials_running(sessions, ticker):
        wait_for(lambda: len(seen) >= 5)
    # Four sessions want a chunk on the same tick; each waits at most three rounds for its turn.
    assert all(len(chunk.ticks["t"]) <= 13 for chunk in seen[1:])


def test_each_session_hands_on_its_first_chunk_at_its_own_phase_then_every_period():
    names = ("phase-a", "phase-b")
    phases = [zlib.crc32(name.encode()) % 50 for name in names]
    assert phases[0] != phases[1]
    chunks: dict[str, list[int]] = {name: [] for name in names}
    sessions = [LiveSession(name, stream=False, flush_every_s=0.5,
                            on_ticks=lambda chunk, name=name: chunks[name].append(len(chunk.ticks["t"])))
                for name in names]
    with trials_running(sessions):
        wait_for(lambda: all(len(c) >= 3 for c in chunks.values()))
    for name, phase in zip(names, phases):
        # Trials that start together hand on their chunks apart: the first is short by the phase.
        assert chunks[name][:3] == [50 - phase, 50, 50]


def _tick_a_little(ticker: SessionTicker) -> Slow:
    session = Slow("rt", 0.0, ticker.tick_s)
    ticker.add(session)
    try:
        wait_for(lambda: session.ticks >= 5)
    finally:
        ticker.stop()
    return session


def test_a_ticker_asked_for_real_time_ticks_under_sched_fifo():
    why_not = realtime_permitted(10)
    if why_not is not None:
        pytest.skip(why_not)
    ticker = SessionTicker(0.01, max_catch_up=5, realtime_priority=10)
    session = _tick_a_little(ticker)
    assert session.policies == {os.SCHED_FIFO} and session.reset_on_fork == bool(RESET_ON_FORK)
    assert ticker.realtime and ticker.realtime_error is None
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the probe and the ticker left this thread alone


def test_a_ticker_at_priority_0_ticks_under_the_normal_policy():
    ticker = SessionTicker(0.01, max_catch_up=5, realtime_priority=0)
    session = _tick_a_little(ticker)
    assert session.policies == {os.SCHED_OTHER}
    assert not ticker.realtime and ticker.realtime_error is None


def test_a_ticker_not_permitted_real_time_says_why_and_ticks_all_the_same(monkeypatch):
    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    assert "CAP_SYS_NICE" in realtime_permitted(10)
    ticker = SessionTicker(0.01, max_catch_up=5, realtime_priority=10)
    session = _tick_a_little(ticker)
    assert session.ticks >= 5 and session.policies == {os.SCHED_OTHER}
    assert not ticker.realtime and "CAP_SYS_NICE" in ticker.realtime_error


def test_a_session_s_own_ticker_takes_its_real_time_priority_and_its_counters_say_so():
    why_not = realtime_permitted(10)
    if why_not is not None:
        pytest.skip(why_not)
    for priority, expected in ((10, True), (0, False)):
        session = LiveSession(f"rt-{priority}", stream=False, realtime_priority=priority)
        session.load(SPEC)
        session.connect()
        session.start()
        try:
            wait_for(lambda: session.timing.ticks >= 3)
            assert session.counters()["realtime"] is expected
        finally:
            session.stop()

