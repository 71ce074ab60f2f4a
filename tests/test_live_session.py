"""Live sessions: the paced thread, presence rules, the watchdog's stop, interruptions and the manager."""

from __future__ import annotations

import asyncio

import threading
import time

import numpy as np
import pytest

from server.control.loop import Command
from server.live.manager import SessionLimitError, SessionManager
from server.live.session import LiveSession
from server.live.trial import LiveSessionError, TrialResult, TrialSpec
from server.web.input_pump import press_start

SPEC = TrialSpec(key="t1", task="pick_place", map="cartesian_ms", time_limit_s=30.0, seed=3)


class Results:
    def __init__(self) -> None:
        self.items: list[TrialResult] = []
        self.event = threading.Event()

    def __call__(self, result: TrialResult) -> None:
        self.items.append(result)
        self.event.set()

    def wait(self, timeout_s: float = 10.0) -> TrialResult:
        assert self.event.wait(timeout_s), "no trial result arrived"
        self.event.clear()
        return self.items[-1]


def wait_for(predicate, timeout_s: float = 5.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.01)


@pytest.fixture
def results() -> Results:
    return Results()


@pytest.fixture
def session(results):
    live = LiveSession("test", on_trial_end=results, stream=False, interrupt_after_s=1.0)
    live.start()
    live.load(SPEC)
    yield live
    live.stop()


def drive(session: LiveSession, axes, seconds: float) -> None:
    """Send input every 20 ms for ``seconds`` (as a browser would)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        session.input.submit(Command(axes=axes))
        time.sleep(0.02)


def test_a_trial_never_starts_without_a_connected_participant(session):
    with pytest.raises(LiveSessionError, match="a trial cannot start without a connected participant"):
        session.start_trial()
    assert session.snapshot().state == "ready"


def test_input_moves_the_arm_and_the_watchdog_stops_it_within_200_ms(session):
    session.connect()
    session.start_trial()
    q0 = session.arm_q()
    drive(session, (0.0, 1.0), 0.5)
    assert np.abs(session.arm_q() - q0).max() > 0.02, "the arm did not follow the input"
    # Input stops: 100 ms of silence trip the watchdog, then the arm must be still within 200 ms.
    time.sleep(0.2)
    q_stopped = session.arm_q()
    time.sleep(0.3)
    drift = np.abs(session.arm_q() - q_stopped).max()
    assert drift < 2e-3, f"the arm kept moving {drift:.4f} rad after the watchdog fired"
    assert session.input.watchdog_trips >= 1
    assert session.snapshot().state == "running"


def test_a_disconnect_interrupts_the_running_trial(session, results):
    session.connect()
    session.start_trial()
    drive(session, (1.0, 0.0), 0.2)
    session.disconnect()
    result = results.wait()
    assert (result.end_reason, result.interruption, result.interrupted) == ("aborted", "disconnect", True)
    assert result.success is False
    assert result.events[0]["kind"] == "trial_start" and result.events[-1] == {
        "t": pytest.approx(result.duration_s), "kind": "trial_end", "detail": "aborted",
    }
    assert len(result.ticks["t"]) == pytest.approx(result.duration_s * 100, abs=2)
    # An interrupted trial may run again (it is repeated), unlike a finished one.
    session.connect()
    session.start_trial()
    assert session.snapshot().state == "running"


def test_every_attempt_carries_the_session_timing_over_it(session, results):
    session.connect()
    drive(session, (0.0, 0.0), 0.15)  # connected and ticking, but no trial yet
    session.start_trial()
    drive(session, (0.0, 1.0), 0.3)
    session.end_trial()
    result = results.wait()
    timing = result.timing
    # Counted over the attempt only (the session ticked before it started, while connected).
    assert timing["ticks"] == pytest.approx(result.duration_s * 100, abs=2)
    assert session.counters()["ticks"] > timing["ticks"]
    assert 0 <= timing["missed_ticks"] <= timing["ticks"] and timing["skipped_ticks"] >= 0
    assert timing["wall_s"] == pytest.approx(result.duration_s, abs=0.2)
    assert timing["real_time_factor"] == pytest.approx(result.duration_s / timing["wall_s"], rel=0.01)
    assert timing["input_to_pose_ms"] == []  # nothing is streamed without a viewer server
    assert len(timing["missed_at_s"]) <= timing["missed_ticks"]
    assert all(0.0 <= t <= result.duration_s for t in timing["missed_at_s"])
    # An interrupted attempt carries its own record too.
    session.load(SPEC)
    session.start_trial()
    drive(session, (0.0, 0.0), 0.1)
    session.disconnect()
    interrupted = results.wait()
    assert interrupted.interrupted
    assert interrupted.timing["ticks"] == pytest.approx(interrupted.duration_s * 100, abs=2)


def test_only_an_observed_session_computes_the_observation(session, results):
    assert session.snapshot().observation is None  # a person's session does not pay for it
    observed = LiveSession("observed", on_trial_end=results, stream=False, observe=True)
    observed.start()
    try:
        observed.load(SPEC)
        observation = observed.snapshot().observation
        assert len(observation.q) == len(observation.q_target) == 7
        assert observation.episode_seed == 3  # the spec's seed starts the first episode
    finally:
        observed.stop()


def test_ticks_that_overrun_their_deadline_are_counted_and_timed(session, results):
    session.connect()
    session.start_trial()
    loop = session._prepared.loop
    original = loop.tick

    def slow_tick(*args, **kwargs):  # a tick that takes 15 ms cannot keep a 10 ms schedule
        time.sleep(0.015)
        return original(*args, **kwargs)

    assert session.missed_tick_times() == []
    loop.tick = slow_tick
    started = time.time()
    drive(session, (0.0, 0.0), 0.6)
    session.end_trial()
    timing = results.wait().timing
    missed_at = session.missed_tick_times()  # wall-clock times, for the benchmarks
    assert len(missed_at) >= timing["missed_ticks"] and missed_at == sorted(missed_at)
    assert started <= missed_at[0] and missed_at[-1] <= time.time()
    assert timing["missed_ticks"] >= timing["ticks"] - 2 > 10
    assert timing["skipped_ticks"] > 0, "falling ever further behind, the thread skips ahead"
    assert timing["real_time_factor"] < 0.9
    assert timing["missed_at_s"] == sorted(timing["missed_at_s"]) and len(timing["missed_at_s"]) >= 10


def test_silence_interrupts_the_trial_after_interrupt_after_s(session, results):
    session.connect()
    session.start_trial()
    session.input.submit(Command())
    result = results.wait(timeout_s=5.0)
    assert result.interruption == "input_lost"
    assert 0.9 <= result.duration_s <= 1.5


def test_the_participant_finishes_and_a_finished_trial_cannot_run_again(session, results):
    session.connect()
    session.start_trial()
    drive(session, (0.0, 0.0), 0.1)
    session.end_trial()
    result = results.wait()
    assert (result.end_reason, result.interruption) == ("participant", None)
    assert session.snapshot().state == "ended"
    with pytest.raises(LiveSessionError, match="trial 't1' has already ended"):
        session.start_trial()


def test_the_start_button_starts_and_finishes_a_trial(results):
    live = LiveSession("buttons", on_trial_end=results, stream=False)
    live.start()
    try:
        live.load(SPEC)
        live.connect()
        live.input.submit(Command(start=True))  # the session's input only reports the button ...
        assert live.snapshot().state == "ready"
        asyncio.run(press_start(live))  # ... the input pump acts on it
        assert live.snapshot().state == "running"
        asyncio.run(press_start(live))
        assert results.wait().end_reason == "participant"
        asyncio.run(press_start(live))  # an ended trial does not start again
        assert live.snapshot().state == "ended"
    finally:
        live.stop()


def test_mode_and_reset_buttons_reach_the_loop_as_events(session, results):
    session.connect()
    session.start_trial()
    session.input.submit(Command(mode=True))
    session.input.submit(Command())
    wait_for(lambda: session.snapshot().mode == 1)
    assert session.snapshot().mode_label == "z-yaw"
    session.input.submit(Command(reset=True))
    session.input.submit(Command())
    drive(session, (0.0, 0.0), 0.1)
    session.abort_trial()
    result = results.wait()
    kinds = [e["kind"] for e in result.events]
    assert kinds[:1] == ["trial_start"] and "mode_switch" in kinds and "reset_voluntary" in kinds
    assert (result.end_reason, result.interruption) == ("aborted", None)


def test_a_spec_without_reset_ignores_the_reset_button(results):
    live = LiveSession("noreset", on_trial_end=results, stream=False)
    live.start()
    try:
        live.load(TrialSpec(key="t", task="pick_place", map="joint_ms", allow_reset=False))
        live.connect()
        live.start_trial()
        live.input.submit(Command(reset=True))
        drive(live, (0.0, 0.0), 0.1)
        live.end_trial()
        assert not any(e["kind"] == "reset_voluntary" for e in results.wait().events)
    finally:
        live.stop()


def test_stopping_a_session_interrupts_and_delivers_its_trial(results):
    live = LiveSession("stop", on_trial_end=results, stream=False)
    live.start()
    live.load(SPEC)
    live.connect()
    live.start_trial()
    live.stop()
    assert results.wait().interruption == "server_stop"
    assert not live.alive


def test_the_manager_bounds_the_number_of_sessions():
    manager = SessionManager(max_sessions=2, stream=False)
    try:
        a = manager.get_or_create("a")
        assert manager.get_or_create("a") is a
        manager.get_or_create("b")
        with pytest.raises(SessionLimitError, match="all 2 live-session slots are in use"):
            manager.get_or_create("c")
        manager.destroy("a")
        assert not a.alive
        manager.get_or_create("c")
        assert sorted(manager.keys()) == ["b", "c"]
    finally:
        manager.stop()
    assert len(manager) == 0


def test_the_manager_reaps_sessions_left_idle():
    manager = SessionManager(max_sessions=2, idle_timeout_s=60.0, stream=False)
    try:
        idle = manager.get_or_create("idle")
        busy = manager.get_or_create("busy")
        busy.connect()
        assert manager.reap_idle(now=1000.0) == []  # idle from now on
        assert manager.reap_idle(now=1059.0) == []
        assert manager.reap_idle(now=1061.0) == ["idle"]
        assert manager.keys() == ["busy"] and not idle.alive
    finally:
        manager.stop()


def test_two_requests_for_one_session_get_the_same_one_while_it_starts(monkeypatch):
    """A participant's viewer and input sockets ask for their session at once: the second waits
    for the first one's start instead of taking the starting session for a dead one."""
    import server.live.manager as manager_module

    class SlowStart(LiveSession):
        created = 0

        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            SlowStart.created += 1

        def start(self) -> None:
            time.sleep(0.3)
            super().start()

    monkeypatch.setattr(manager_module, "LiveSession", SlowStart)
    manager = SessionManager(max_sessions=2, stream=False)
    manager.start()
    try:
        got: list = []
        threads = [threading.Thread(target=lambda: got.append(manager.get_or_create("p1"))) for _ in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(10)
        assert len(got) == 3 and got[0] is got[1] is got[2] and got[0].alive
        assert SlowStart.created == 1 and manager.keys() == ["p1"]
    finally:
        manager.stop()
