"""The pipe between a session's child process and its handle: what goes over it, and when."""

from __future__ import annotations

import math

from server.live.snapshot import IDLE, SessionSnapshot
from server.live.worker import SessionProcess, _Outbox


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
    outbox = _Outbox(pipe)
    assert outbox.publish(READY, counters())
    assert not outbox.publish(READY, counters())  # an idle session: nothing new, nothing sent
    assert not outbox.publish(SessionSnapshot(**vars(READY)), counters())  # equal counts as unchanged
    assert pipe.sent == [("state", READY, counters())]


def test_an_unchanged_snapshot_is_not_sent_again_with_new_counters():
    pipe = Pipe()
    outbox = _Outbox(pipe)
    outbox.publish(READY, counters(ticks=5))
    outbox.publish(READY, counters(ticks=15))
    running = SessionSnapshot(state="running", key="t1", connected=True, time_left_s=29.9)
    outbox.publish(running, counters(ticks=25))
    assert pipe.sent == [
        ("state", READY, counters(ticks=5)),
        ("state", None, counters(ticks=15)),
        ("state", running, counters(ticks=25)),
    ]


def test_a_snapshot_that_went_out_with_a_reply_is_not_sent_again():
    pipe = Pipe()
    outbox = _Outbox(pipe)
    outbox.publish(IDLE, counters())
    outbox.reply(7, True, None, READY)
    outbox.publish(READY, counters(ticks=3))
    outbox.publish(IDLE, counters(ticks=3))  # back to what the last publish had: it must still go out
    assert pipe.sent == [
        ("state", IDLE, counters()),
        ("reply", 7, True, None, READY),
        ("state", None, counters(ticks=3)),
        ("state", IDLE, counters(ticks=3)),
    ]


def test_the_handle_keeps_its_snapshot_when_a_state_comes_without_one():
    handle = SessionProcess("pipe", stream=False)
    handle._conn = Pipe([
        ("state", READY, counters(ticks=5)),
        ("state", None, counters(ticks=15, missed=1)),
        ("stopped",),
    ])
    handle._read()
    assert handle.snapshot() is READY
    assert handle.timing.ticks == 15 and handle.timing.missed == 1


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
