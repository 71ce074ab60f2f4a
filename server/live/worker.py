"""Live sessions in child processes, behind the same interface as :class:`LiveSession`
(:class:`~server.live.contract.SessionHandle`).

Python runs one thread at a time per process. A session's process uses 0.06-0.08 of a core (100
ticks of physics, 33 pose frames and their serialisation per second; ``bench-sessions`` reports it
per thread), and in one interpreter six or seven sessions, each on its own thread, already contend
for its lock until every tick waits for it and misses its deadline. In a process of its own each
session has its own interpreter: its simulation thread competes only with its own viser server, and
the operating system spreads the sessions over the cores.

A *host* process (:class:`SessionHost`) runs :class:`LiveSession` objects (each with its viser server on
127.0.0.1): one by default, or up to ``live_sessions_per_process``, which one thread then ticks
back to back (:mod:`server.live.ticker`; cheaper a tick, but a late round makes all of them miss:
``benchmarks/README.md``, "Sessions sharing a process"). :class:`HostPool` places the web
server's sessions on hosts. :class:`SessionProcess` is the web server's handle on one session; it
talks to it over its host's one pipe, every message carrying the session's id:

* handle → session: its start (``open``), input samples (fire and forget, about 30 a second),
  method calls with a reply (``load``, ``start_trial``, ...), delivery confirmations, ``close``;
* session → handle: the HUD snapshot and the counters ten times a second when they changed (the
  snapshot only when it changed; an idle session sends nothing), call replies (with a fresh
  snapshot), each second of a running trial's ticks (when the handle has ``on_ticks``),
  and each finished trial (the rest of its ticks included), which the handle passes to
  ``on_trial_end`` on its executor, after the chunks, and then confirms, so the HUD says "saved"
  only once the web server has stored it; ``closed`` after the last of them.

Hosts are forked from a *forkserver* started before the web server's threads, with the heavy
modules (MuJoCo, viser, the maps) preloaded, so a new session starts in a fraction of a second.
"""

from __future__ import annotations

import functools
import itertools
import math
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future
from typing import Any

from server.control.loop import Command
from server.live.session import LiveSession
from server.live.delivery import SerialLane, delivery_pool
from server.live.remote import RemoteHandle
from server.live.snapshot import IDLE, SessionSnapshot
from server.live.ticker import SessionTicker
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


class _Pipe:
    """The child's end of the pipe, which every thread of the child sends on, one message at a time."""

    def __init__(self, conn) -> None:
        self._conn = conn
        self._lock = threading.Lock()

    def send(self, message: tuple) -> None:
        with self._lock:
            self._conn.send(message)


class _Outbox:
    """One session's messages on the child's pipe (each carries the session's id after its kind).
    It keeps the HUD snapshot and the counters that the handle last received, so that a state that
    did not change is not sent again (an idle session's pipe stays quiet) and an unchanged snapshot
    is not pickled again."""

    def __init__(self, pipe: _Pipe, session_id: str) -> None:
        self._pipe = pipe
        self.session_id = session_id
        self._lock = threading.Lock()
        self._snapshot: SessionSnapshot | None = None
        self._counters: dict[str, Any] | None = None

    def send(self, kind: str, *body: Any) -> None:
        self._pipe.send((kind, self.session_id, *body))

    def reply(self, call_id: int, ok: bool, value: Any, snapshot: SessionSnapshot) -> None:
        """A call's reply, with the snapshot as the call left it."""
        with self._lock:
            self.send("reply", call_id, ok, value, snapshot)
            self._snapshot = snapshot

    def publish(self, snapshot: SessionSnapshot, counters: dict[str, Any]) -> bool:
        """Send the state if it changed since the handle last heard: the snapshot (None when the
        handle has it already) and the counters. True if a message went out."""
        with self._lock:
            same_snapshot = snapshot is self._snapshot or snapshot == self._snapshot
            if same_snapshot and _same_counters(self._counters, counters):
                return False
            self.send("state", None if same_snapshot else snapshot, counters)
            self._snapshot, self._counters = snapshot, counters
            return True


class _Host:
    """What a host process runs: its sessions, their shared ticker and their deliveries."""

    def __init__(self, conn) -> None:
        self.pipe = _Pipe(conn)
        self.results = delivery_pool()
        self.sessions: dict[str, tuple[LiveSession, _Outbox]] = {}
        self.tickers: dict[float, SessionTicker] = {}  # one per tick period (every session has 100 Hz)
        self.lock = threading.Lock()

    def open(self, session_id: str, options: dict[str, Any], stream_ticks: bool) -> LiveSession:
        outbox = _Outbox(self.pipe, session_id)
        rate_hz = float(options.get("rate_hz", 100.0))
        with self.lock:
            if session_id in self.sessions:
                raise LiveSessionError(f"session {session_id!r} runs in this process already")
            ticker = self.tickers.get(rate_hz)
            if ticker is None:
                ticker = self.tickers[rate_hz] = SessionTicker(
                    1.0 / rate_hz, max_catch_up=int(options.get("max_catch_up", 5)),
                    realtime_priority=int(options.get("realtime_priority", 0)))
        session = LiveSession(
            session_id, on_trial_end=lambda result: outbox.send("trial_end", result), executor=self.results,
            confirm_delivery=True, on_ticks=(lambda chunk: outbox.send("ticks", chunk)) if stream_ticks else None,
            ticker=ticker, **options,
        )
        session.start()
        with self.lock:
            self.sessions[session_id] = (session, outbox)
        return session

    def close(self, session_id: str) -> None:
        """Stop the session; ``closed`` goes out after its last delivery (an interrupted trial)."""
        with self.lock:
            entry = self.sessions.pop(session_id, None)
        if entry is None:
            self.pipe.send(("closed", session_id))
            return
        session, outbox = entry
        session.stop()
        session._hand_on(lambda: outbox.send("closed"))

    def publish_forever(self, stop: threading.Event) -> None:
        while not stop.wait(PUBLISH_INTERVAL_S):
            with self.lock:
                entries = list(self.sessions.values())
            for session, outbox in entries:
                counters = session.counters()
                counters.pop("latencies_s")  # large, and only benchmarks read it (through a call)
                try:
                    outbox.publish(session.snapshot(), counters)
                except (OSError, EOFError, BrokenPipeError):
                    return

    def handle(self, message: tuple) -> bool:
        """Act on one message from the web server; False once it says stop."""
        kind = message[0]
        if kind == "input":
            _, session_id, axes, gripper, mode, reset, start, received_at = message
            entry = self.sessions.get(session_id)
            if entry is not None:
                entry[0].input.submit(Command(axes=axes, gripper=gripper, mode=mode, reset=reset, start=start),
                                      received_at=received_at)
        elif kind == "call":
            _, session_id, call_id, name, args, kwargs = message
            entry = self.sessions.get(session_id)
            if entry is None:
                self.pipe.send(("reply", session_id, call_id, False,
                                LiveSessionError(f"session {session_id!r} is not running"), IDLE))
                return True
            session, outbox = entry
            try:
                value, ok = getattr(session, name)(*args, **kwargs), True
            except Exception as exc:  # noqa: BLE001 - sent back and raised in the handle
                value, ok = exc, False
            outbox.reply(call_id, ok, value, session.snapshot())
        elif kind == "open":
            _, session_id, call_id, options, stream_ticks = message
            try:
                session, ok, value = self.open(session_id, options, stream_ticks), True, None
                snapshot = session.snapshot()
            except Exception as exc:  # noqa: BLE001 - sent back and raised in the handle
                ok, value, snapshot = False, exc, IDLE
            self.pipe.send(("reply", session_id, call_id, ok, value, snapshot))
        elif kind == "delivered":
            _, session_id, number, saved = message
            entry = self.sessions.get(session_id)
            if entry is not None:
                entry[0].mark_delivered(number, saved=saved)
        elif kind == "close":
            self.close(message[1])
        elif kind == "stop":
            return False
        return True

    def shut_down(self) -> None:
        """Stop every session (running trials are interrupted and still go out), then the ticker."""
        with self.lock:
            entries = list(self.sessions.values())
            self.sessions.clear()
        for session, _ in entries:
            session.stop()
        self.results.shutdown(wait=True)
        for ticker in self.tickers.values():
            ticker.stop()


def _host_main(conn) -> None:
    host = _Host(conn)
    stop = threading.Event()
    threading.Thread(target=host.publish_forever, args=(stop,), name="live-publish", daemon=True).start()
    try:
        for message in _received(conn):
            if not host.handle(message):
                break
    finally:
        stop.set()
        host.shut_down()
        try:
            host.pipe.send(("stopped",))
        except (OSError, EOFError, BrokenPipeError):
            pass
        conn.close()


# ---- the host process, seen from the web server ----------------------------------------------------


class SessionHost:
    """A child process that hosts live sessions (see the module docstring; :class:`HostPool`
    bounds how many); the web server's end of its pipe. :class:`SessionProcess` handles open their
    sessions in it."""

    def __init__(self) -> None:
        #: Sessions placed here (by :class:`HostPool`), open or opening.
        self.placed = 0
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._handles: dict[str, SessionProcess] = {}
        self._calls: dict[int, Future] = {}
        self._call_ids = itertools.count()
        self._process = None
        self._conn = None
        self._reader: threading.Thread | None = None
        self._stopped = threading.Event()

    def start(self) -> None:
        with self._lock:
            if self._process is not None:
                return
            context = process_context()
            parent, child = context.Pipe(duplex=True)
            process = context.Process(target=_host_main, args=(child,), name="live-host", daemon=True)
            try:
                process.start()
            finally:
                child.close()
            self._conn, self._process = parent, process
            self._reader = threading.Thread(target=self._read, name="live-pipe", daemon=True)
            self._reader.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the process (its sessions' running trials are interrupted and still delivered)."""
        with self._lock:
            process, self._process = self._process, None
        if process is None:
            return
        try:
            self.send(("stop",))
        except LiveSessionError:
            pass
        self._stopped.wait(timeout_s)
        if self._reader is not None:
            self._reader.join(timeout_s)
        process.join(timeout_s)
        if process.is_alive():
            process.kill()

    @property
    def alive(self) -> bool:
        process = self._process
        return process is not None and process.is_alive() and not self._stopped.is_set()

    @property
    def pid(self) -> int | None:
        process = self._process
        return None if process is None else process.pid

    def send(self, message: tuple) -> None:
        if self._conn is None or self._stopped.is_set():
            raise LiveSessionError("the session's process is not running")
        try:
            with self._send_lock:
                self._conn.send(message)
        except (OSError, BrokenPipeError) as exc:
            raise LiveSessionError(f"the session's process has stopped: {exc}") from None

    def request(self, message: Callable[[int], tuple], timeout_s: float) -> Any:
        """Send the message ``message(call_id)`` and wait for its reply's value (raised if it failed)."""
        call_id = next(self._call_ids)
        future: Future = Future()
        self._calls[call_id] = future
        try:
            self.send(message(call_id))
            ok, value = future.result(timeout_s)
        finally:
            self._calls.pop(call_id, None)
        if not ok:
            raise value
        return value

    def open(self, handle: SessionProcess) -> None:
        """Start ``handle``'s session here."""
        self.start()
        with self._lock:
            self._handles[handle.session_id] = handle
        try:
            self.request(lambda call_id: ("open", handle.session_id, call_id, handle.options,
                                          handle.on_ticks is not None), CALL_TIMEOUT_S)
        except BaseException:
            with self._lock:
                self._handles.pop(handle.session_id, None)
            raise

    def close(self, session_id: str, timeout_s: float) -> None:
        """Stop that session (its running trial is interrupted and still delivered) and wait for it."""
        with self._lock:
            handle = self._handles.get(session_id)
        if handle is None:
            return
        try:
            self.send(("close", session_id))
        except LiveSessionError:
            pass
        handle._closed.wait(timeout_s)
        with self._lock:
            self._handles.pop(session_id, None)

    def _read(self) -> None:
        for message in _received(self._conn):
            kind = message[0]
            if kind == "stopped":
                break
            handle = self._handles.get(message[1])
            if kind == "reply":
                _, _, call_id, ok, value, snapshot = message
                if handle is not None:
                    handle._snapshot = snapshot
                future = self._calls.get(call_id)
                if future is not None:
                    future.set_result((ok, value))
            elif handle is not None:
                handle._received(kind, message[2:])
        self._stopped.set()
        for future in list(self._calls.values()):
            if not future.done():
                future.set_result((False, LiveSessionError("the session's process has stopped")))
        with self._lock:
            handles = list(self._handles.values())
        for handle in handles:
            handle._closed.set()


class HostPool:
    """The host processes of a web server's sessions: each holds up to ``per_process`` sessions.

    A new session goes to a process of its own while there are fewer processes than ``spread``
    (the machine's cores by default), so a few sessions still use every core; after that to the
    process with the fewest sessions that has room, or to a new one. A process whose last session
    closed is stopped.
    """

    def __init__(self, per_process: int = 1, *, spread: int | None = None) -> None:
        if per_process < 1:
            raise ValueError(f"sessions per process must be at least 1, got {per_process}")
        self.per_process = int(per_process)
        self.spread = max(1, int(spread if spread is not None else (os.cpu_count() or 1)))
        self._hosts: list[SessionHost] = []
        self._lock = threading.Lock()

    def acquire(self) -> SessionHost:
        """A started host with room for one more session, which is counted as placed there."""
        with self._lock:
            self._hosts = [h for h in self._hosts if h.alive or h.pid is None]
            open_hosts = [h for h in self._hosts if h.placed < self.per_process]
            if not open_hosts or (len(self._hosts) < self.spread and all(h.placed for h in open_hosts)):
                host = SessionHost()
                self._hosts.append(host)
            else:
                host = min(open_hosts, key=lambda h: h.placed)
            host.placed += 1
        try:
            host.start()
        except BaseException:
            self.release(host)
            raise
        return host

    def release(self, host: SessionHost) -> None:
        """A session placed on ``host`` has closed; an emptied host is stopped."""
        with self._lock:
            host.placed -= 1
            emptied = host.placed <= 0
            if emptied and host in self._hosts:
                self._hosts.remove(host)
        if emptied:
            host.stop()

    def hosts(self) -> list[SessionHost]:
        with self._lock:
            return list(self._hosts)

    def stop(self) -> None:
        """Stop every host."""
        with self._lock:
            hosts, self._hosts = self._hosts, []
        for host in hosts:
            host.stop()


# ---- the handle in the web server ----------------------------------------------------------------


class SessionProcess(RemoteHandle):
    """A :class:`LiveSession` in a child process; same interface (:class:`~server.live.contract.SessionHandle`).

    Args:
        session_id: Unique id.
        on_trial_end: Called with each :class:`TrialResult` on ``executor`` (in this process).
        executor: Where ``on_trial_end`` runs; a private one-thread pool when None.
        on_ticks: Called with each :class:`TickChunk` of a running trial (see
            :class:`LiveSession`), on ``executor``, in order with ``on_trial_end``.
        hosts: The :class:`HostPool` whose processes the session may share with others; None: a
            process of its own, stopped with the session.
        **options: :class:`LiveSession` options (``rate_hz``, ``stream_every``, ``watchdog_s``,
            ``interrupt_after_s``, ``stream``, ``max_catch_up``, ``observe``, ``realtime_priority``:
            a shared process's ticker takes its first session's).
    """

    def __init__(
        self,
        session_id: str,
        *,
        on_trial_end: Callable[[TrialResult], None] | None = None,
        executor: Executor | None = None,
        on_ticks: Callable[[TickChunk], None] | None = None,
        hosts: HostPool | None = None,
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
        self._hosts = hosts
        self._host: SessionHost | None = None
        self._closed = threading.Event()

    # ---- lifecycle -------------------------------------------------------------------------------

    def start(self) -> None:
        if self._host is not None:
            return
        host = self._hosts.acquire() if self._hosts is not None else SessionHost()
        self._closed.clear()
        try:
            host.open(self)
        except BaseException:
            self._release(host)
            raise
        self._host = host

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the session (a running trial is interrupted and still delivered), then wait for it."""
        host, self._host = self._host, None
        if host is None:
            return
        host.close(self.session_id, timeout_s)
        self._release(host)
        if self._own_executor:
            self.executor.shutdown(wait=True)

    def _release(self, host: SessionHost) -> None:
        if self._hosts is not None:
            self._hosts.release(host)
        else:
            host.stop()

    @property
    def alive(self) -> bool:
        host = self._host
        return host is not None and host.alive and not self._closed.is_set()

    @property
    def pid(self) -> int | None:
        """The id of the process the session runs in (None before :meth:`start` and after :meth:`stop`)."""
        host = self._host
        return None if host is None else host.pid

    # ---- the pipe --------------------------------------------------------------------------------

    def _send(self, message: tuple) -> None:
        host = self._host
        if host is None:
            raise LiveSessionError(f"session {self.session_id!r} is not running")
        try:
            host.send(message)
        except LiveSessionError:
            raise LiveSessionError(f"session {self.session_id!r} has stopped") from None

    def _send_input(self, command: Command, received_at: float) -> None:
        self._send(("input", self.session_id, command.axes, command.gripper, bool(command.mode),
                    bool(command.reset), bool(command.start), received_at))

    def _call(self, name: str, *args: Any, timeout_s: float = CALL_TIMEOUT_S, **kwargs: Any) -> Any:
        host = self._host
        if host is None or self._closed.is_set():
            raise LiveSessionError(f"session {self.session_id!r} is not running")
        try:
            return host.request(lambda call_id: ("call", self.session_id, call_id, name, args, kwargs), timeout_s)
        except LiveSessionError:
            if self._closed.is_set() or not host.alive:
                raise LiveSessionError(f"session {self.session_id!r} has stopped") from None
            raise

    def _received(self, kind: str, body: tuple) -> None:
        """A message from the session (its host's reader thread passes it on)."""
        if kind == "state":
            if body[0] is not None:  # None: the snapshot did not change
                self._snapshot = body[0]
            self._counters = body[1]
        elif kind == "ticks":
            self._lane.submit(functools.partial(self._deliver_ticks, body[0]))
        elif kind == "trial_end":
            self._lane.submit(functools.partial(self._deliver, body[0]))
        elif kind == "closed":
            self._closed.set()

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
            self._send(("delivered", self.session_id, result.number, saved))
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
