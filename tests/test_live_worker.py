"""The pipe between a session process and its handles: what goes over it, and when; and the
processes that host several sessions."""

from __future__ import annotations

import math
import time

import pytest

from server.live.snapshot import IDLE, SessionSnapshot
from server.live.trial import LiveSessionError
from server.live.worker import HostPool, SessionHost, SessionProcess, _Outbox, _Pipe


class Pipe:
    """One end of a pipe that records what is sent, and replays ``incoming`` to a reader."""

    def __init__(self, incoming: list[tuple] | None = None) -> None:
        self.sent: list[tuple] = []
        self.incoming = list(incoming or [])

    def send(self, message: tuple) -> None:
        self.sent.append(message)

    def recv(self) -> tuple:
        if not self.incoming:
            raise EOFError
        return self.incoming.pop(0)


READY = SessionSnapshot(state="ready", key="t1", label="Interface A", connected=True, time_left_s=30.0)


def counters(ticks: int = 0, **changes) -> dict:
    return {"ticks": ticks, "missed": 0, "wall_s": 0.0, "real_time_factor": math.nan, "last_error": None} | changes


def test_a_state_that_did_not_change_is_not_sent_again():
    pipe = Pipe()
    outbox = _Outbox(_Pipe(pipe), "s1")
    assert outbox.publish(READY, counters())
    assert not outbox.publish(READY, counters())  # an idle session: nothing new, nothing sent
    assert not outbox.publish(SessionSnapshot(**vars(READY)), counters())  # equal counts as unchanged
    assert pipe.sent == [("state", "s1", READY, counters())]


def test_an_unchanged_snapshot_is_not_sent_again_with_new_counters():
    pipe = Pipe()
    outbox = _Outbox(_Pipe(pipe), "s1")
    outbox.publish(READY, counters(ticks=5))
    outbox.publish(READY, counters(ticks=15))
    running = SessionSnapshot(state="running", key="t1", connected=True, time_left_s=29.9)
    outbox.publish(running, counters(ticks=25))
    assert pipe.sent == [
        ("state", "s1", READY, counters(ticks=5)),
        ("state", "s1", None, counters(ticks=15)),
        ("state", "s1", running, counters(ticks=25)),
    ]


def test_a_snapshot_that_went_out_with_a_reply_is_not_sent_again():
    pipe = Pipe()
    outbox = _Outbox(_Pipe(pipe), "s1")
    outbox.publish(IDLE, counters())
    outbox.reply(7, True, None, READY)
    outbox.publish(READY, counters(ticks=3))
    outbox.publish(IDLE, counters(ticks=3))  # back to what the last publish had: it must still go out
    assert pipe.sent == [
        ("state", "s1", IDLE, counters()),
        ("reply", "s1", 7, True, None, READY),
        ("state", "s1", None, counters(ticks=3)),
        ("state", "s1", IDLE, counters(ticks=3)),
    ]


def test_the_handle_keeps_its_snapshot_when_a_state_comes_without_one():
    host = SessionHost()
    handle, other = SessionProcess("pipe", stream=False), SessionProcess("other", stream=False)
    host._handles = {"pipe": handle, "other": other}
    host._conn = Pipe([
        ("state", "pipe", READY, counters(ticks=5)),
        ("state", "other", IDLE, counters(ticks=99)),
        ("state", "pipe", None, counters(ticks=15, missed=1)),
        ("stopped",),
    ])
    host._read()
    assert handle.snapshot() is READY
    assert handle.timing.ticks == 15 and handle.timing.missed == 1
    assert other.timing.ticks == 99  # each message reaches its own session's handle
    assert handle._closed.is_set() and other._closed.is_set()  # the process stopped: so did they


def test_the_benchmarks_read_a_child_s_missed_ticks_and_its_threads_through_the_handle():
    from server.live.trial import TrialSpec

    handle = SessionProcess("bench-reads", stream=False)
    handle.start()
    try:
        handle.load(TrialSpec(key="t1", task="pick_place", robot="panda", map="cartesian_ms", seed=1))
        times = handle.missed_tick_times()  # a round trip to the child's LiveSession
        assert isinstance(times, list) and all(isinstance(t, float) for t in times)
        assert any(name.startswith("live-") for name in handle.thread_cpu_s())
    finally:
        handle.stop()
    assert not handle.alive


def test_a_session_process_s_simulation_thread_runs_real_time_when_asked():
    from server.live.ticker import realtime_permitted
    from server.live.trial import TrialSpec

    why_not = realtime_permitted(10)
    if why_not is not None:
        pytest.skip(why_not)
    handle = SessionProcess("rt-child", stream=False, realtime_priority=10)
    handle.start()
    try:
        handle.load(TrialSpec(key="t1", task="pick_place", robot="panda", map="cartesian_ms", seed=1))
        handle.connect()
        deadline = time.monotonic() + 20
        while handle.counters()["ticks"] < 3:
            assert time.monotonic() < deadline, "the session does not tick"
            time.sleep(0.05)
        assert handle.counters()["realtime"] is True  # its ticker, in the child, got SCHED_FIFO
    finally:
        handle.stop()


def test_sessions_of_one_pool_share_a_process_and_each_keeps_its_own_state():
    from server.live.trial import TrialSpec

    pool = HostPool(2, spread=1)
    spec = TrialSpec(key="t1", task="pick_place", robot="panda", map="cartesian_ms", seed=1)
    a, b = SessionProcess("shared-a", stream=False, hosts=pool), SessionProcess("shared-b", stream=False, hosts=pool)
    c = SessionProcess("shared-c", stream=False, hosts=pool)
    try:
        for handle in (a, b, c):
            handle.start()
        assert a.pid == b.pid != c.pid  # two a process, the third in a new one
        a.load(spec)
        a.connect()
        a.start_trial()
        b.load(spec)
        deadline = time.monotonic() + 10
        while a.counters()["ticks"] < 20:
            assert time.monotonic() < deadline, "the shared session does not tick"
            time.sleep(0.05)
        assert b.counters()["ticks"] == 0  # loaded but nobody connected: not ticked
        assert a.counters()["ticks"] >= 20 and a.arm_q() is not None
        pid = a.pid
        a.stop()
        assert not a.alive and b.alive and b.pid == pid  # the process goes on for the other
        assert b.arm_q() is not None
        b.stop()
        assert pid not in {h.pid for h in pool.hosts()}  # emptied, so stopped
        assert not _running(pid)
    finally:
        for handle in (a, b, c):
            handle.stop()
        pool.stop()
    assert pool.hosts() == []


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] not in ("Z", "X")
    except OSError:
        return False


def test_a_pool_spreads_sessions_over_the_cores_before_it_fills_a_process(monkeypatch):
    monkeypatch.setattr(SessionHost, "start", lambda self: None)  # placement only: no processes
    pool = HostPool(3, spread=2)
    hosts = [pool.acquire() for _ in range(7)]
    first, second = hosts[0], hosts[1]
    assert first is not second
    assert hosts[:6].count(first) == 3 and hosts[:6].count(second) == 3  # then both are full
    assert hosts[6] not in (first, second)
    pool.release(hosts[6])
    assert hosts[6] not in pool.hosts()  # emptied: gone
    assert [h.placed for h in pool.hosts()] == [3, 3]


def test_a_pool_refuses_no_room():
    with pytest.raises(ValueError, match="at least 1"):
        HostPool(0)


def test_a_shared_process_that_dies_ends_all_its_sessions_and_a_new_one_takes_its_place():
    import os
    import signal

    from server.live.manager import SessionManager

    manager = SessionManager(isolation="process", sessions_per_process=2, stream=False)
    manager.hosts.spread = 1
    manager.start()
    try:
        a, b = manager.get_or_create("dies-a"), manager.get_or_create("dies-b")
        assert a.pid == b.pid and a.alive and b.alive
        os.kill(a.pid, signal.SIGKILL)
        deadline = time.monotonic() + 10
        while a.alive or b.alive:
            assert time.monotonic() < deadline, "the handles did not notice their process died"
            time.sleep(0.02)
        with pytest.raises(LiveSessionError, match="stopped|not running"):
            a.counters()
        again = manager.get_or_create("dies-a")  # the dead one is replaced, in a new process
        assert again is not a and again.alive and again.pid != a.pid
        assert again.counters()["ticks"] == 0
    finally:
        manager.stop()
    assert manager.hosts.hosts() == []


def test_a_process_that_cannot_start_reports_why_and_leaves_no_host_behind(monkeypatch):
    import multiprocessing.process

    def refuse(self):
        raise OSError("no processes left")

    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", refuse)
    pool = HostPool(2)
    handle = SessionProcess("cannot-start", stream=False, hosts=pool)
    with pytest.raises(OSError, match="no processes left"):
        handle.start()
    assert pool.hosts() == [] and not handle.alive
