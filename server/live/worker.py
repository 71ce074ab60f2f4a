"""A live session in its own process, behind the same interface as :class:`LiveSession`
(:class:`~server.live.contract.SessionHandle`).

Python runs one thread at a time per process. A session's process uses 0.06-0.08 of a core (100
ticks of physics, 33 pose frames and their serialisation per second; ``bench-sessions`` reports it
per thread), and in one interpreter six or seven sessions already contend for its lock until every
tick waits for it and misses its deadline. In a process of
its own each session has its own interpreter: its simulation thread competes only with its own
viser server, and the operating system spreads the sessions over the cores.

:class:`SessionProcess` is the web server's handle on such a session. Its child process runs a
:class:`LiveSession` (simulation thread and viser server on 127.0.0.1) and talks to the handle over
one pipe:

* handle → child: input samples (fire and forget, about 30 a second), method calls with a reply
  (``load``, ``start_trial``, ...), delivery confirmations, stop;
* child → handle: the HUD snapshot and the counters ten times a second when they changed (the
  snapshot only when it changed; an idle session sends nothing), call replies (with a fresh
  snapshot), each second of a running trial's ticks (when the handle has ``on_ticks``),
  and each finished trial (the rest of its ticks included), which the handle passes to
  ``on_trial_end`` on its executor, after the chunks, and then confirms, so the HUD says "saved"
  only once the web server has stored it.

Children are forked from a *forkserver* started before the web server's threads, with the heavy
modules (MuJoCo, viser, the maps) preloaded, so a new session starts in a fraction of a second.
"""

from __future__ import annotations

import functools
import itertools
import math
import multiprocessing
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future
from typing import Any

from server.control.loop import Command
from server.live.session import LiveSession
from server.live.delivery import SerialLane, delivery_pool
from server.live.remote import RemoteHandle
from server.live.snapshot import SessionSnapshot
from server.live.trial import LiveSessionError, TickChunk, TrialResult, TrialSpec

PRELOAD = ["server.live.session", "server.live.worker", "viser", "mujoco", "models"]
PUBLISH_INTERVAL_S = 0.1
CALL_TIMEOUT_S = 120.0

_context_lock = threading.Lock()
_context: Any = None


def process_context():
    """The multiprocessing context the sessions are started from (a preloaded forkserver)."""
    global _context
    with _context_lock:
        if _context is None:
            context = multiprocessing.get_context("forkserver")
            context.set_forkserver_preload(PRELOAD)
            _context = context
        return _context


# ---- the child process ---------------------------------------------------------------------------


def _received(conn) -> Iterator[tuple]:
    """The messages that arrive on ``conn``, until the other end closes it."""
    while True:
        try:
            yield conn.recv()
        except (EOFError, OSError):
            return


def _same_counters(a: dict[str, Any] | None, b: dict[str, Any]) -> bool:
    """Whether two counters dicts are equal, a NaN (an unset real-time factor) equal to a NaN."""
    if a is None or a.keys() != b.keys():
        return False
    return all(x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
               for x, y in zip(a.values(), (b[k] for k in a)))


class _Outbox:
    """The child's end of the pipe: sends one message at a time, and keeps the HUD snapshot and
    the counters that the handle last received, so that a state that did not change is not sent
    again (an idle session's pipe stays quiet) and an unchanged snapshot is not pickled again."""

    def __init__(self, conn) -> None:
        self._conn = conn
        self._lock = threading.Lock()
        self._snapshot: SessionSnapshot | None = None
        self._counters: dict[str, Any] | None = None

    def send(self, message: tuple) -> None:
        with self._lock:
            self._conn.send(message)

    def reply(self, call_id: int, ok: bool, value: Any, snapshot: SessionSnapshot) -> None:
        """A call's reply, with the snapshot as the call left it."""
        with self._lock:
            self._conn.send(("reply", call_id, ok, value, snapshot))
            self._snapshot = snapshot

    def publish(self, snapshot: SessionSnapshot, counters: dict[str, Any]) -> bool:
        """Send the state if it changed since the handle last heard: the snapshot (None when the
        handle has it already) and the counters. True if a message went out."""
        with self._lock:
            same_snapshot = snapshot is self._snapshot or snapshot == self._snapshot
            if same_snapshot and _same_counters(self._counters, counters):
                return False
            self._conn.send(("state", None if same_snapshot else snapshot, counters))
            self._snapshot, self._counters = snapshot, counters
            return True


def _child_main(conn, session_id: str, options: dict[str, Any], stream_ticks: bool = False) -> None:
    outbox = _Outbox(conn)
    send = outbox.send
    results = delivery_pool()
    session = LiveSession(
        session_id, on_trial_end=lambda result: send(("trial_end", result)), executor=results,
        confirm_delivery=True, on_ticks=(lambda chunk: send(("ticks", chunk))) if stream_ticks else None,
        **options,
    )
    session.start()
    stop = threading.Event()

    def publish() -> None:
        while not stop.wait(PUBLISH_INTERVAL_S):
            counters = session.counters()
            counters.pop("latencies_s")  # large, and only benchmarks read it (through a call)
            try:
                outbox.publish(session.snapshot(), counters)
            except (OSError, EOFError, BrokenPipeError):
                return

    threading.Thread(target=publish, name="live-publish", daemon=True).start()
    try:
        for message in _received(conn):
            kind = message[0]
            if kind == "input":
                _, axes, gripper, mode, reset, start, received_at = message
                session.input.submit(
                    Command(axes=axes, gripper=gripper, mode=mode, reset=reset, start=start), received_at=received_at
                )
            elif kind == "call":
                _, call_id, name, args, kwargs = message
                try:
                    value, ok = getattr(session, name)(*args, **kwargs), True
                except Exception as exc:  # noqa: BLE001 - sent back and raised in the handle
                    value, ok = exc, False
                outbox.reply(call_id, ok, value, session.snapshot())
            elif kind == "delivered":
                _, number, saved = message
                session.mark_delivered(number, saved=saved)
            elif kind == "stop":
                break
    finally:
        stop.set()
        session.stop()
        results.shutdown(wait=True)  # interrupted trials still go out
        try:
            send(("stopped",))
        except (OSError, EOFError, BrokenPipeError):
            pass
        conn.close()


# ---- the handle in the web server ----------------------------------------------------------------


class SessionProcess(RemoteHandle):
    """A :class:`LiveSession` in a child process; same interface (:class:`~server.live.contract.SessionHandle`).

    Args:
        session_id: Unique id.
        on_trial_end: Called with each :class:`TrialResult` on ``executor`` (in this process).
        executor: Where ``on_trial_end`` runs; a private one-thread pool when None.
        on_ticks: Called with each :class:`TickChunk` of a running trial (see
            :class:`LiveSession`), on ``executor``, in order with ``on_trial_end``.
        **options: :class:`LiveSession` options (``rate_hz``, ``stream_every``, ``watchdog_s``,
            ``interrupt_after_s``, ``stream``, ``max_catch_up``, ``observe``).
    """

    def __init__(
        self,
        session_id: str,
        *,
        on_trial_end: Callable[[TrialResult], None] | None = None,
        executor: Executor | None = None,
        on_ticks: Callable[[TickChunk], None] | None = None,
        **options: Any,
    ) -> None:
        self.session_id = session_id
        self.on_trial_end = on_trial_end
        self.on_ticks = on_ticks
        self._own_executor = executor is None
        self.executor = executor or delivery_pool()
        self._lane = SerialLane(self.executor)
        self.options = options
        self._init_remote(options)
        self.tick_s = 1.0 / self.rate_hz
        self.stream_every = int(options.get("stream_every", 3))
        self.viewer_port: int | None = None
        self._connections = 0
        self._send_lock = threading.Lock()
        self._calls: dict[int, Future] = {}
        self._call_ids = itertools.count()
        self._process = None
        self._conn = None
        self._reader: threading.Thread | None = None
        self._stopped = threading.Event()

    # ---- lifecycle -------------------------------------------------------------------------------

    def start(self) -> None:
        if self._process is not None:
            return
        context = process_context()
        parent, child = context.Pipe(duplex=True)
        self._conn = parent
        self._process = context.Process(
            target=_child_main, args=(child, self.session_id, self.options, self.on_ticks is not None),
            name=f"live-{self.session_id[:12]}",
            daemon=True,
        )
        self._process.start()
        child.close()
        self._reader = threading.Thread(target=self._read, name=f"live-pipe-{self.session_id[:8]}", daemon=True)
        self._reader.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the child (a running trial is interrupted and still delivered), then wait for it."""
        if self._process is None:
            return
        try:
            self._send(("stop",))
        except LiveSessionError:
            pass
        self._stopped.wait(timeout_s)
        if self._reader is not None:
            self._reader.join(timeout_s)
        self._process.join(timeout_s)
        if self._process.is_alive():
            self._process.kill()
        self._process = None
        if self._own_executor:
            self.executor.shutdown(wait=True)

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    @property
    def pid(self) -> int | None:
        """The child process's id (None before :meth:`start` and after :meth:`stop`)."""
        return None if self._process is None else self._process.pid

    # ---- the pipe --------------------------------------------------------------------------------

    def _send(self, message: tuple) -> None:
        if self._conn is None:
            raise LiveSessionError(f"session {self.session_id!r} is not running")
        try:
            with self._send_lock:
                self._conn.send(message)
        except (OSError, BrokenPipeError) as exc:
            raise LiveSessionError(f"session {self.session_id!r} has stopped: {exc}") from None

    def _send_input(self, command: Command, received_at: float) -> None:
        self._send(("input", command.axes, command.gripper, bool(command.mode), bool(command.reset),
                    bool(command.start), received_at))

    def _call(self, name: str, *args: Any, timeout_s: float = CALL_TIMEOUT_S, **kwargs: Any) -> Any:
        call_id = next(self._call_ids)
        future: Future = Future()
        self._calls[call_id] = future
        self._send(("call", call_id, name, args, kwargs))
        try:
            ok, value = future.result(timeout_s)
        finally:
            self._calls.pop(call_id, None)
        if not ok:
            raise value
        return value

    def _read(self) -> None:
        for message in _received(self._conn):
            kind = message[0]
            if kind == "state":
                if message[1] is not None:  # None: the snapshot did not change
                    self._snapshot = message[1]
                self._counters = message[2]
            elif kind == "reply":
                _, call_id, ok, value, snapshot = message
                self._snapshot = snapshot
                future = self._calls.get(call_id)
                if future is not None:
                    future.set_result((ok, value))
            elif kind == "ticks":
                self._lane.submit(functools.partial(self._deliver_ticks, message[1]))
            elif kind == "trial_end":
                self._lane.submit(functools.partial(self._deliver, message[1]))
            elif kind == "stopped":
                break
        self._stopped.set()
        for future in list(self._calls.values()):
            if not future.done():
                future.set_result((False, LiveSessionError(f"session {self.session_id!r} has stopped")))

    def _deliver_ticks(self, chunk: TickChunk) -> None:
        try:
            self.on_ticks(chunk)
        except Exception as exc:  # noqa: BLE001 - reported on the dashboard
            self._local_error = f"saving ticks failed: {exc!r}"

    def _deliver(self, result: TrialResult) -> None:
        saved = True
        try:
            if self.on_trial_end is not None:
                self.on_trial_end(result)
        except Exception as exc:  # noqa: BLE001 - reported on the HUD and the dashboard
            saved = False
            self._local_error = f"saving trial {result.key!r} failed: {exc!r}"
        try:
            self._send(("delivered", result.number, saved))
        except LiveSessionError:
            pass

    # ---- the LiveSession interface ---------------------------------------------------------------

    def load(self, spec: TrialSpec) -> None:
        self._call("load", spec)
        self._spec = spec
        described = self._call("describe")
        self.viewer_port, self._scene_info = described["viewer_port"], described["scene_info"]

    def connect(self) -> None:
        self._connections += 1
        self.input.clear()
        self._call("connect")

    def disconnect(self) -> None:
        self._connections = max(0, self._connections - 1)
        if self._connections == 0:
            self.input.clear()
        try:
            self._call("disconnect")
        except LiveSessionError:
            pass

    @property
    def connected(self) -> bool:
        return self._connections > 0

    def claim_input(self) -> bool:
        """The newest input connection takes over: a running trial is interrupted; True if one was."""
        return self.interrupt_trial("disconnect")

    def thread_cpu_s(self) -> dict[str, float]:
        """CPU time [s] of each thread of the child process, by name (one round trip)."""
        return self._call("thread_cpu_s")

    def missed_tick_times(self) -> list[float]:
        """The child's :meth:`LiveSession.missed_tick_times` (one round trip)."""
        return self._call("missed_tick_times")

    async def serve_viewer(self, websocket) -> None:
        """Relay an authorised browser websocket to the child's viser server (on this machine's loopback)."""
        from server.live.proxy import relay_viewer

        await relay_viewer(websocket, self.viewer_port)
