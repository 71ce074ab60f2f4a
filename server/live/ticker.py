"""The thread that paces live sessions: one session's, or several ticked back to back.

Every :class:`~server.live.session.LiveSession` is ticked by a :class:`SessionTicker`. By default
each session has one of its own (a thread named ``live-`` and the session id's first 8
characters). A process that hosts several sessions (:mod:`server.live.worker`) gives them one
shared ticker instead: each period it ticks every session that has something to simulate, one
after the other, then sleeps until the next period.

Why share: a tick that follows a sleep runs on cold caches. The physics of one pick-and-place tick
costs about 96 µs back to back and 200-250 µs paced at 100 Hz (``teleop-study bench``); a session's
whole tick about 0.69 ms of CPU alone and 0.48 ms beside seven others on one thread. One thread per
host also wakes the machine 100 times a second instead of 100 times per session. The price: a
round that ends late makes every session in it miss. With 16 sessions on 2 cores the shared tick
cost 18-26 % less CPU and missed far more, so the web server keeps one session a process by
default (``benchmarks/README.md``, "Sessions sharing a process").

The schedule is :class:`~server.control.pacing.TickScheduler`'s, shared: a period's deadline is the
same for all its sessions. A session's tick is *missed* when it finishes after that deadline (a
session later in the round waits for the ones before it, which is lateness it really has); the
deadlines the round skips to catch up count as skipped for every session it ticked.

A running trial hands on a chunk of its ticks every second (:meth:`LiveSession._flush_ticks`),
whose expansion and pickling run on the process's delivery thread and hold the interpreter's lock
for about a millisecond. Sessions whose trials started together would all do it in the same round
and stall the ticker for the length of several; a ticker lets one session a round hand on a chunk
(:meth:`SessionTicker.take_flush`), so they follow one another a period apart.

**Real-time scheduling.** A ticker's thread asks the kernel for the real-time policy
``SCHED_FIFO`` at ``realtime_priority`` (the setting ``live_realtime_priority``, default 10; 0
leaves it at the normal policy), as robot control loops do: a tick that wakes then runs at once,
ahead of every normal thread (the web server, the browsers of a benchmark), instead of waiting its
turn for a core; only other real-time threads come first. A session's viewer loop (viser's
event-loop thread, which sends the frames) runs one priority lower, so that frames still leave
when every core is busy. The process needs ``CAP_SYS_NICE`` (root, or a container or service
granted it); without it the ticker says why (:attr:`SessionTicker.realtime_error`) and runs at the
normal policy. A thread's children start at the normal policy (``SCHED_RESET_ON_FORK``), and the
kernel keeps 5 % of every second for normal threads whatever the real-time ones want
(``sched_rt_runtime_us``). With 16 sessions on the 2-core machine, twelve ``bench-sessions`` runs
each beside one at the normal policy right after it: all 16 held 100 Hz in 6 of 12 with it
and 2 of 12 without, and it missed fewer ticks in 11 of the 12 pairs (median 12 against 140 missed
ticks of 32 000), at the same CPU a tick (``benchmarks/README.md``, "Real-time simulation
threads").
"""

from __future__ import annotations

import os
import threading
import time
from typing import TYPE_CHECKING

from server.control.pacing import TickScheduler

if TYPE_CHECKING:
    from server.live.session import LiveSession

#: The name of a ticker that several sessions share (the benchmarks count it as simulation).
SHARED_NAME = "live-ticker"


def enter_realtime(priority: int) -> str | None:
    """Put the calling thread under ``SCHED_FIFO`` at ``priority`` (1-99); None when it now runs
    so, else why not (0 asks for nothing and gives ``"off"``)."""
    if priority <= 0:
        return "off"
    if not hasattr(os, "sched_setscheduler"):
        return "this platform has no real-time scheduling (os.sched_setscheduler)"
    try:
        # A child forked from the thread would otherwise inherit the policy.
        policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
        os.sched_setscheduler(0, policy, os.sched_param(int(priority)))
    except PermissionError:
        return (f"SCHED_FIFO at priority {priority} is not permitted: the server needs CAP_SYS_NICE "
                "(root, or e.g. docker run --cap-add SYS_NICE, or systemd's AmbientCapabilities=CAP_SYS_NICE)")
    except OSError as exc:
        return f"SCHED_FIFO at priority {priority} failed: {exc}"
    return None


def realtime_permitted(priority: int) -> str | None:
    """Whether a ticker of this process would get ``SCHED_FIFO`` at ``priority``: None if so, else
    why not (tried on a throwaway thread, so the caller's own policy is left alone)."""
    answer: list[str | None] = []
    probe = threading.Thread(target=lambda: answer.append(enter_realtime(priority)), name="realtime-probe")
    probe.start()
    probe.join()
    return answer[0]


class SessionTicker:
    """One thread that ticks its sessions every ``tick_s``, back to back.

    Args:
        tick_s: Tick period in [s]; every session it ticks must have this period.
        max_catch_up: Periods behind the schedule from which the round skips ahead.
        name: The thread's name.
        realtime_priority: ``SCHED_FIFO`` priority of the thread (1-99), or 0 for the normal
            policy; see the module's docstring.

    The thread starts with the first :meth:`add` and runs until :meth:`stop`. With no session to
    tick it waits for :meth:`wake` (a session loaded, connected or stopped), then starts the
    schedule afresh.
    """

    def __init__(self, tick_s: float, *, max_catch_up: int, name: str = SHARED_NAME,
                 realtime_priority: int = 0) -> None:
        self.tick_s = float(tick_s)
        self.realtime_priority = int(realtime_priority)
        #: Whether the thread runs under ``SCHED_FIFO`` (known once it has started).
        self.realtime = False
        #: Why it does not, when it was asked to (None otherwise).
        self.realtime_error: str | None = None
        self.max_catch_up = int(max_catch_up)
        self.name = name
        self._sessions: tuple[LiveSession, ...] = ()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._flush_free = True
        #: Rounds ticked so far (a round ticks every due session once).
        self.rounds = 0

    def take_flush(self) -> bool:
        """Whether the session being ticked may hand on its tick chunk in this round (one may)."""
        free, self._flush_free = self._flush_free, False
        return free

    def add(self, session: LiveSession) -> None:
        """Tick ``session`` from the next period on (starts the thread if needed)."""
        if abs(session.tick_s - self.tick_s) > 1e-12:
            raise ValueError(f"session {session.session_id!r} ticks every {session.tick_s} s, "
                             f"this ticker every {self.tick_s} s")
        with self._lock:
            if session not in self._sessions:
                self._sessions = (*self._sessions, session)
            if self._thread is None:
                self._stop.clear()
                self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
                self._thread.start()
        self.wake()

    def remove(self, session: LiveSession) -> None:
        """Stop ticking ``session`` from the next round on (its tick in a round under way may
        still run: :meth:`LiveSession.stop` waits for it)."""
        with self._lock:
            self._sessions = tuple(s for s in self._sessions if s is not session)
        self.wake()

    def __len__(self) -> int:
        return len(self._sessions)

    def wake(self) -> None:
        """End an idle wait now (something may have become tickable)."""
        self._wake.set()

    @property
    def alive(self) -> bool:
        thread = self._thread
        return thread is not None and thread.is_alive()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread (the sessions stay as they are)."""
        self._stop.set()
        self._wake.set()
        with self._lock:
            thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)

    def _run(self) -> None:
        if self.realtime_priority > 0:
            self.realtime_error = enter_realtime(self.realtime_priority)
            self.realtime = self.realtime_error is None
        clock = time.perf_counter
        schedule = TickScheduler(self.tick_s, max_catch_up=self.max_catch_up, clock=clock)
        schedule.restart()
        stop = self._stop
        while not stop.is_set():
            sessions = self._sessions
            due = [s for s in sessions if s._due()]
            if len(due) < len(sessions):
                now = clock()
                for session in sessions:
                    if session not in due:
                        session._pause(now)
            if not due:
                # Nothing to simulate: idle until woken, then restart the schedule.
                self._wake.wait(0.1)
                self._wake.clear()
                schedule.restart()
                continue
            slot_start, deadline = schedule.slot_start, schedule.next_deadline
            self._flush_free = True
            self.rounds += 1
            ticked = []
            for session in due:
                done = session._paced_tick(slot_start, clock)
                if done is not None:
                    ticked.append((session, done))
            if not ticked:  # every tick failed (each session was reset): start afresh
                schedule.restart()
                continue
            pace = schedule.finish(ticked[-1][1])  # sleeps until the next period is due
            for session, done in ticked:
                session._paced(missed=done > deadline, skipped=pace.skipped)
