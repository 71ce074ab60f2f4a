"""Live sessions as Ray actors: ``teleop-study serve --ray ADDRESS`` (issue 13).

:class:`SessionActor` holds what a :class:`~server.live.worker.SessionProcess` child holds: a
:class:`~server.live.session.LiveSession` (scene, control loop on its own thread at 100 Hz, the
input watchdog, and a viser server bound to 127.0.0.1 of the actor's node). :class:`RaySession`
is the web server's handle on it, behind the same interface as the other two
(:class:`~server.live.contract.SessionHandle`), so the web layer does not know where a session runs.

What travels, and how:

* **Calls** (``load``, ``start_trial``, ``counters``, ...): one actor method call each, whose reply
  carries a fresh HUD snapshot, as the process handle's pipe replies do.
* **Input**: fire-and-forget calls in their own one-thread concurrency group, numbered so that a
  late one never overtakes a newer one.
* **State and results**: the handle's poller long-polls :meth:`SessionActor.poll` (at most
  :data:`POLL_WAIT_S` apart). Each reply has the snapshot, the counters and the *events* since the
  last one: each second of a running trial's ticks and each finished trial. The handle stores an
  event through ``on_ticks``/``on_trial_end`` and acknowledges it in its next poll; the actor keeps
  every event until it is acknowledged. A result is shown as saved once the handle has confirmed it
  (:meth:`SessionActor.delivered`). Workers never write to the database.
* **Viewer**: the browser's viewer websocket ends at the web server, which checks its token, as
  for any session; the handle relays its frames through :meth:`SessionActor.viewer_recv` and
  :meth:`SessionActor.viewer_send` to a websocket the actor opens to its own loopback viser
  server. Nothing on a worker node listens beyond its loopback except Ray itself.

**Several web servers.** Actors are *named* (``<namespace>/<key>``, see :func:`actor_name`) and
*detached*, so any web server of the deployment reaches the same session with ``ray.get_actor``
and the death of the web server that created it does not end it. Each web server is an *owner*
id; the owner that connected the participant's input last receives the events. An owner not heard
from for :data:`OWNER_TIMEOUT_S` is gone: the next owner to poll gets its unacknowledged events, a
participant who reconnects to another web server takes the running trial over (it goes on), and
after :data:`STALE_CONNECTIONS_S` its input connections are dropped.

**A node that dies** takes the actor with it: the handle's calls and polls fail, it is no longer
``alive`` and calls ``on_lost`` once, and the web runtime stores the running attempt as
interrupted with the ticks it had acknowledged. The next load creates a new actor on a node with
room. An actor that no web server polls for :data:`ORPHAN_TIMEOUT_S` stops itself.

**Room.** Each actor asks for :data:`SESSION_CPUS` of a CPU and, when the cluster declares it, one
unit of the custom resource ``session_slots`` (start every node with ``--resources
'{"session_slots": N}'``, N the sessions it holds at 100 Hz). When no node has room the handle
raises :class:`~server.live.manager.SessionLimitError`: the participant gets the "busy" page.
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import logging
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import ray
import ray.exceptions

from server.control.loop import Command
from server.live.delivery import SerialLane, delivery_pool
from server.live.manager import SessionLimitError
from server.live.remote import RemoteHandle
from server.live.snapshot import SessionSnapshot
from server.live.trial import LiveSessionError, TickChunk, TrialResult, TrialSpec

log = logging.getLogger(__name__)

#: The Ray namespace the session actors live in, unless a deployment names its own.
NAMESPACE = "teleop-study"
#: The custom resource a node declares for the sessions it holds at 100 Hz.
SLOT_RESOURCE = "session_slots"
#: The CPU share each session asks for: a session process uses 0.07-0.08 of a core at 100 Hz
#: (``bench-sessions``, CPU per session process), and an actor serves the Ray calls of its polls, input
#: and viewer relay besides. The node's ``session_slots`` are what bound its sessions.
SESSION_CPUS = 0.15
#: How long a poll waits in the actor for an event before it returns the state alone, in [s].
POLL_WAIT_S = 0.1
#: An owner (web server) not heard from for this long has gone, in [s] (a live one polls every
#: :data:`POLL_WAIT_S` or so).
OWNER_TIMEOUT_S = 1.0
#: The input connections of an owner gone this long are dropped, in [s]: the time a participant has
#: to reconnect to another web server. Meanwhile the input watchdog holds the arm still, and a
#: running trial is interrupted for lost input only after this long (instead of the session's
#: ``interrupt_after_s``).
STALE_CONNECTIONS_S = 10.0
#: An actor polled by no web server for this long stops itself, in [s].
ORPHAN_TIMEOUT_S = 120.0
#: How long a new actor may take to start on its node before the cluster counts as full, in [s].
READY_TIMEOUT_S = 60.0
#: How long a call may take, in [s] (as the process handle's pipe calls).
CALL_TIMEOUT_S = 120.0
#: Frames the actor buffers for one viewer that the web server does not fetch; past it the viewer
#: link closes (the browser's viewer reconnects and gets the whole scene again).
MAX_VIEWER_BACKLOG = 2048
#: The methods of :class:`LiveSession` a handle may call through :meth:`SessionActor.call`.
CALLS = frozenset({
    "load", "unload", "describe", "start_trial", "end_trial", "abort_trial", "reset_episode",
    "interrupt_trial", "arm_q", "counters",
})


def actor_name(key: str, namespace: str = NAMESPACE) -> str:
    """The actor name of the session ``key`` (the manager's key) in a deployment's namespace."""
    return f"{namespace}/{key}"


def _boot_id() -> str:
    """This machine's boot id: two processes with the same one share ``time.monotonic()``."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return uuid.uuid4().hex  # unknown: never taken for the same machine


# ---- the actor ---------------------------------------------------------------------------------


class _ViewerLink:
    """One browser viewer's connection from the actor to its loopback viser server."""

    def __init__(self, port: int, subprotocol: str | None) -> None:
        import websockets.sync.client
        from websockets.typing import Subprotocol

        self.socket = websockets.sync.client.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol(subprotocol)] if subprotocol else None,
            max_size=64 * 1024 * 1024, compression=None, open_timeout=5,
        )
        self.frames: collections.deque[bytes] = collections.deque()
        self.ready = threading.Condition()
        self.closed = False
        threading.Thread(target=self._read, name="viewer-link", daemon=True).start()

    def _read(self) -> None:
        try:
            for frame in self.socket:
                if isinstance(frame, bytes):
                    with self.ready:
                        self.frames.append(frame)
                        overflow = len(self.frames) > MAX_VIEWER_BACKLOG
                        self.ready.notify_all()
                    if overflow:
                        break
        except Exception:  # noqa: BLE001 - the viser server went away: the link closes
            pass
        self.close()

    def take(self, wait_s: float) -> list[bytes] | None:
        with self.ready:
            if not self.frames and not self.closed:
                self.ready.wait(wait_s)
            if not self.frames and self.closed:
                return None
            frames = list(self.frames)
            self.frames.clear()
            return frames

    def close(self) -> None:
        with self.ready:
            self.closed = True
            self.ready.notify_all()
        try:
            self.socket.close()
        except Exception:  # noqa: BLE001 - closing a closed socket
            pass


@ray.remote(
    max_restarts=0,
    concurrency_groups={"input": 1, "poll": 4, "calls": 4, "viewer": 32},
)
class SessionActor:
    """A :class:`LiveSession` on a Ray node (see the module docstring).

    Args:
        session_id: The manager's key.
        options: :class:`LiveSession` options.
        stream_ticks: Hand on each second of a running trial's ticks as an event (the web
            server's ``on_ticks``).
    """

    def __init__(self, session_id: str, options: dict[str, Any], stream_ticks: bool = True) -> None:
        from server.live.session import LiveSession

        self._events: list[tuple[int, str, Any]] = []
        self._seq = itertools.count()
        self._changed = threading.Condition()
        self._owner: str | None = None
        #: The owner whose input connection opened last (the participant's window in charge).
        self._input_owner: str | None = None
        self._seen: dict[str, float] = {}
        #: Polls begun, by owner (a live owner begins one about every POLL_WAIT_S).
        self._polls: collections.Counter[str] = collections.Counter()
        self._connections: collections.Counter[str] = collections.Counter()
        self._input_seq: dict[str, int] = {}
        self._viewers: dict[str, _ViewerLink] = {}
        self._boot_id = _boot_id()
        self._lock = threading.RLock()
        self._results = delivery_pool()
        self.session = LiveSession(
            session_id, on_trial_end=lambda result: self._emit("trial_end", result), executor=self._results,
            confirm_delivery=True, on_ticks=(lambda chunk: self._emit("ticks", chunk)) if stream_ticks else None,
            **options,
        )
        self.session.start()
        self._interrupt_after_s = self.session.interrupt_after_s
        self._last_poll = time.monotonic()
        threading.Thread(target=self._watch_owners, name="session-owners", daemon=True).start()

    # ---- events --------------------------------------------------------------------------------

    def _emit(self, kind: str, payload: Any) -> None:
        with self._changed:
            self._events.append((next(self._seq), kind, payload))
            self._changed.notify_all()

    def _owner_alive(self, owner: str | None, now: float) -> bool:
        return owner is not None and now - self._seen.get(owner, -1e9) < OWNER_TIMEOUT_S

    def _watch_owners(self) -> None:
        """While the web server holding the input has gone, give the participant time to reconnect
        to another; drop its connections once stale; stop when orphaned."""
        while True:
            time.sleep(0.25)
            now = time.monotonic()
            with self._lock:
                holders = [o for o, n in self._connections.items() if n]
                failing_over = bool(holders) and not any(self._owner_alive(o, now) for o in holders)
                self.session.interrupt_after_s = (
                    max(self._interrupt_after_s, STALE_CONNECTIONS_S) if failing_over else self._interrupt_after_s
                )
                for owner in [o for o in holders if now - self._seen.get(o, -1e9) > STALE_CONNECTIONS_S]:
                    self._drop_connections(owner)
            if now - self._last_poll > ORPHAN_TIMEOUT_S:
                log.warning("session %s: no web server for %.0f s, stopping", self.session.session_id, ORPHAN_TIMEOUT_S)
                self.session.stop()
                ray.kill(ray.get_runtime_context().current_actor, no_restart=True)
                return

    def _drop_connections(self, owner: str) -> None:
        for _ in range(self._connections.pop(owner, 0)):
            self.session.disconnect()

    def _state(self) -> dict[str, Any]:
        counters = self.session.counters()
        counters.pop("latencies_s")  # large; only benchmarks read it, through counters()
        return {
            "snapshot": self.session.snapshot(), "counters": counters,
            "connections": sum(self._connections.values()), "owner": self._owner,
            "input_owner": self._input_owner,
        }

    @ray.method(concurrency_group="poll")
    def poll(self, owner: str, after: int, acked: int, wait_s: float = POLL_WAIT_S) -> dict[str, Any]:
        """The state, and for the current owner the events after ``after`` (those up to ``acked``,
        stored by that owner, are dropped). An owner that finds the current one gone takes over."""
        now = time.monotonic()
        self._seen[owner] = now
        self._polls[owner] += 1
        self._last_poll = now
        with self._changed:
            if self._owner is None or (self._owner != owner and not self._owner_alive(self._owner, now)):
                self._owner = owner
            mine = self._owner == owner
            if mine:
                self._events = [event for event in self._events if event[0] > acked]
            if not (mine and any(seq > after for seq, _, _ in self._events)):
                self._changed.wait(wait_s)
            events = [event for event in self._events if event[0] > after] if self._owner == owner else []
        return {**self._state(), "events": events}

    @ray.method(concurrency_group="calls")
    def delivered(self, number: int, saved: bool) -> None:
        """The owner stored result ``number`` (``saved``) or failed to."""
        self.session.mark_delivered(number, saved=saved)

    # ---- calls ---------------------------------------------------------------------------------

    @ray.method(concurrency_group="calls")
    def ready(self) -> dict[str, Any]:
        """Where the actor runs, what it has loaded, and its state (the handle's first call)."""
        return {
            "node_id": ray.get_runtime_context().get_node_id(), "spec": self.session.spec,
            **self.session.describe(), **self._state(),
        }

    @ray.method(concurrency_group="calls")
    def call(self, name: str, args: tuple, kwargs: dict) -> tuple[bool, Any, SessionSnapshot]:
        if name not in CALLS:
            return False, LiveSessionError(f"{name!r} is not a session call"), self.session.snapshot()
        try:
            value, ok = getattr(self.session, name)(*args, **kwargs), True
        except Exception as exc:  # noqa: BLE001 - raised again in the handle
            value, ok = exc, False
        return ok, value, self.session.snapshot()

    @ray.method(concurrency_group="calls")
    def connect(self, owner: str) -> SessionSnapshot:
        """An input connection of ``owner`` opened: it becomes the owner."""
        with self._lock:
            self._seen[owner] = time.monotonic()
            self._owner = self._input_owner = owner
            self._connections[owner] += 1
            gripper = self.session.input.sample().trigger
            self.session.connect()  # the new connection starts neutral...
            if self.session.snapshot().state == "running":
                # ...and a trial carried over from a web server that has gone counts its silence
                # from now (the gripper stays as it was: a held block is not dropped).
                self.session.input.submit(Command(gripper=gripper), received_at=time.monotonic())
        return self.session.snapshot()

    @ray.method(concurrency_group="calls")
    def disconnect(self, owner: str) -> SessionSnapshot:
        with self._lock:
            if self._connections.get(owner, 0) > 0:
                self._connections[owner] -= 1
                self.session.disconnect()
        return self.session.snapshot()

    @ray.method(concurrency_group="calls")
    def claim_input(self, owner: str) -> tuple[bool, SessionSnapshot]:
        """``owner``'s newest connection takes over the input. A trial running under another live
        connection is interrupted; one whose web server has gone runs on under this one.

        Whether another owner with a connection is alive is decided by whether it begins two more
        polls within :data:`OWNER_TIMEOUT_S` (a live one polls every :data:`POLL_WAIT_S` or so; a
        dead one can have at most one poll still queued here)."""
        asked = time.monotonic()
        polls = dict(self._polls)
        while True:
            with self._lock:
                others = [o for o, n in self._connections.items() if n and o != owner]
                waiting = [o for o in others if self._polls[o] < polls.get(o, 0) + 2]
                if not waiting or time.monotonic() - asked > OWNER_TIMEOUT_S:
                    for other in waiting:  # not heard from since the claim: gone
                        self._drop_connections(other)
                    live = sum(self._connections.values()) - 1
                    interrupted = live > 0 and self.session.interrupt_trial("disconnect")
                    return interrupted, self.session.snapshot()
            time.sleep(0.02)

    @ray.method(concurrency_group="calls")
    def shutdown(self, owner: str, force: bool) -> bool:
        """Stop the session (a running trial is interrupted; its result stays until acknowledged)
        unless another web server polls it and ``force`` is false. True if it stopped."""
        now = time.monotonic()
        others = [o for o in self._seen if o != owner and self._owner_alive(o, now)]
        if others and not force:
            self._seen.pop(owner, None)
            self._drop_connections(owner)
            return False
        for link in list(self._viewers.values()):
            link.close()
        self._owner = owner
        self.session.stop()
        self._results.shutdown(wait=True)
        return True

    # ---- input ---------------------------------------------------------------------------------

    @ray.method(concurrency_group="input")
    def submit(self, owner: str, seq: int, command: tuple, received_at: float, sent_at: float, boot_id: str) -> None:
        """One input sample. On the web server's machine its arrival time there is used as it is
        (the same monotonic clock); elsewhere, its arrival here less the time it spent there."""
        if seq <= self._input_seq.get(owner, -1):
            return  # overtaken by a newer one
        self._input_seq[owner] = seq
        if boot_id != self._boot_id:
            received_at = time.monotonic() - max(0.0, sent_at - received_at)
        axes, gripper, mode, reset, start = command
        self.session.input.submit(
            Command(axes=axes, gripper=gripper, mode=mode, reset=reset, start=start), received_at=received_at,
        )

    # ---- viewer --------------------------------------------------------------------------------

    @ray.method(concurrency_group="viewer")
    def viewer_open(self, link_id: str, subprotocol: str | None) -> bool:
        port = self.session.viewer_port
        if port is None:
            return False
        try:
            self._viewers[link_id] = _ViewerLink(port, subprotocol)
        except (OSError, TimeoutError, Exception):  # noqa: BLE001 - the viewer is unavailable
            return False
        return True

    @ray.method(concurrency_group="viewer")
    def viewer_recv(self, link_id: str, wait_s: float = 1.0) -> list[bytes] | None:
        link = self._viewers.get(link_id)
        frames = None if link is None else link.take(wait_s)
        if frames is None:
            self._viewers.pop(link_id, None)
        return frames

    @ray.method(concurrency_group="viewer")
    def viewer_send(self, link_id: str, data: bytes) -> None:
        link = self._viewers.get(link_id)
        if link is not None and not link.closed:
            try:
                link.socket.send(data)
            except Exception:  # noqa: BLE001 - closed meanwhile
                link.close()

    @ray.method(concurrency_group="viewer")
    def viewer_close(self, link_id: str) -> None:
        link = self._viewers.pop(link_id, None)
        if link is not None:
            link.close()


# ---- the handle in the web server ----------------------------------------------------------------


class RaySession(RemoteHandle):
    """A :class:`LiveSession` in a Ray actor; same interface (:class:`~server.live.contract.SessionHandle`).

    Args:
        session_id: The manager's key; the actor is named after it (:func:`actor_name`).
        on_trial_end: Called with each :class:`TrialResult` on ``executor``.
        executor: Where ``on_trial_end`` and ``on_ticks`` run; a private one-thread pool when None.
        on_ticks: Called with each :class:`TickChunk` of a running trial, in order with ``on_trial_end``.
        on_lost: Called once (on ``executor``) with this handle when its actor is lost (its node died).
        namespace: The deployment's Ray namespace.
        owner: This web server's owner id (one per :class:`~server.live.manager.SessionManager`).
        cpus: The CPU share the actor asks for.
        resources: Custom resources the actor asks for besides its session slot (to keep it on
            some nodes).
        **options: :class:`LiveSession` options.

    :meth:`start` joins the actor of this name if one exists (another web server created it, or
    this one before a restart), else creates it on a node with room.
    """

    def __init__(
        self,
        session_id: str,
        *,
        on_trial_end: Callable[[TrialResult], None] | None = None,
        executor: Executor | None = None,
        on_ticks: Callable[[TickChunk], None] | None = None,
        on_lost: Callable[[RaySession], None] | None = None,
        namespace: str = NAMESPACE,
        owner: str | None = None,
        cpus: float = SESSION_CPUS,
        resources: dict[str, float] | None = None,
        **options: Any,
    ) -> None:
        self.session_id = session_id
        self.on_trial_end = on_trial_end
        self.on_ticks = on_ticks
        self.on_lost = on_lost
        self.namespace = namespace
        self.owner = owner or uuid.uuid4().hex
        self.cpus = float(cpus)
        self.resources = dict(resources or {})
        self.boot_id = _boot_id()
        self._own_executor = executor is None
        self.executor = executor or delivery_pool()
        self._lane = SerialLane(self.executor)
        self.options = options
        self._init_remote(options)
        self.stream_every = int(options.get("stream_every", 3))
        self.viewer_port: int | None = None  # the viewer is reached through the actor (serve_viewer)
        self._input_seq = itertools.count()
        self.node_id: str | None = None
        #: The ``end_reason`` of an attempt this session's loss interrupts.
        self.lost_reason = "node_lost"
        self.joined = False
        self._actor = None
        self._remote_connections = 0
        self._input_owner: str | None = None
        self._connections = 0
        self._after = -1
        self._acked = -1
        self._lost = False
        #: When the latest poll that returned no event began (``time.monotonic()``).
        self._empty_poll_at = -1.0
        self._stopped = threading.Event()
        self._starting = threading.Lock()
        self._ready = threading.Event()
        self._poller: threading.Thread | None = None

    # ---- lifecycle -------------------------------------------------------------------------------

    def start(self) -> None:
        """Join or create the actor and wait until it runs (a second caller waits for the first).

        Raises:
            SessionLimitError: No node has room.
            LiveSessionError: The actor could not start.
        """
        with self._starting:
            if self._ready.is_set():
                return
            try:
                self._start()
            except BaseException:
                self._lost = True
                raise
            finally:
                self._ready.set()

    def _start(self) -> None:
        name = actor_name(self.session_id, self.namespace)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while True:
            try:
                actor, self.joined = ray.get_actor(name, namespace=self.namespace), True
            except ValueError:
                actor, self.joined = self._create(name), False
            try:
                ready = ray.get(actor.ready.remote(), timeout=max(1.0, deadline - time.monotonic()))
                break
            except ray.exceptions.GetTimeoutError:
                _kill(actor)
                raise SessionLimitError(
                    "no node of the cluster has room for another live session; try again in a few minutes"
                ) from None
            except ray.exceptions.RayActorError as exc:
                # The named actor of a lost session, not yet released: make sure it is gone, then
                # create a new one.
                _kill(actor)
                if time.monotonic() > deadline:
                    raise LiveSessionError(f"the live session {self.session_id!r} could not start: {exc}") from None
                time.sleep(0.5)
        self._actor = actor
        self.node_id = ready["node_id"]
        self._spec, self._scene_info = ready["spec"], ready["scene_info"]
        self._take_state(ready)
        self._poller = threading.Thread(target=self._poll, name=f"ray-poll-{self.session_id[:8]}", daemon=True)
        self._poller.start()

    def _create(self, name: str):
        resources = ray.available_resources()
        needs_slot = SLOT_RESOURCE in ray.cluster_resources()
        short = [name for name, amount in self.resources.items() if resources.get(name, 0.0) < amount]
        if resources.get("CPU", 0.0) < self.cpus or (needs_slot and resources.get(SLOT_RESOURCE, 0.0) < 1) or short:
            raise SessionLimitError("every node of the cluster is full; try again in a few minutes")
        options: dict[str, Any] = {
            "name": name, "namespace": self.namespace, "lifetime": "detached", "get_if_exists": True,
            "num_cpus": self.cpus, "scheduling_strategy": "SPREAD",
        }
        wanted = {**self.resources, **({SLOT_RESOURCE: 1} if needs_slot else {})}
        if wanted:
            options["resources"] = wanted
        return SessionActor.options(**options).remote(self.session_id, self.options, self.on_ticks is not None)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the actor (a running trial is interrupted and still stored), then kill it."""
        self._end(timeout_s, force=True)

    def leave(self, timeout_s: float = 10.0) -> None:
        """This web server stops: stop the actor as :meth:`stop` does, unless another web server
        polls it, which then carries on with it."""
        self._end(timeout_s, force=False)

    def _end(self, timeout_s: float, *, force: bool) -> None:
        if self._actor is None:
            return
        actor = self._actor
        stopped = False
        if not self._lost:
            try:
                stopped = ray.get(actor.shutdown.remote(self.owner, force), timeout=timeout_s)
            except (ray.exceptions.RayError, TimeoutError):
                stopped = True
        if stopped and not self._lost:
            self._wait_drained(timeout_s)
        self._stopped.set()
        if self._poller is not None:
            self._poller.join(timeout_s)
        if stopped:
            _kill(actor)
        self._actor = None
        if self._own_executor:
            self.executor.shutdown(wait=True)

    def _wait_drained(self, timeout_s: float) -> None:
        """Wait until the poller has stored every event the stopped actor still held: a poll that
        began after the stop found nothing new, and everything fetched is acknowledged."""
        stopped_at = time.monotonic()
        deadline = stopped_at + timeout_s
        while time.monotonic() < deadline and not self._lost:
            if self._empty_poll_at > stopped_at and self._acked >= self._after:
                return
            time.sleep(0.02)

    @property
    def alive(self) -> bool:
        """Starting or running: not lost, not stopped."""
        return not self._lost and not self._stopped.is_set()

    def _running_actor(self):
        """The actor, once started; raises :class:`LiveSessionError` when there is none."""
        self._ready.wait(READY_TIMEOUT_S)
        if self._actor is None or self._lost:
            raise LiveSessionError(f"session {self.session_id!r} is not running")
        return self._actor

    @property
    def actor(self):
        """The Ray actor handle (tests and benchmarks)."""
        return self._actor

    # ---- polling ---------------------------------------------------------------------------------

    def _take_state(self, state: dict[str, Any]) -> None:
        self._snapshot = state["snapshot"]
        self._counters = state["counters"]
        self._remote_connections = int(state["connections"])
        self._input_owner = state.get("input_owner")

    def _poll(self) -> None:
        failures = 0
        while not self._stopped.is_set():
            began = time.monotonic()
            try:
                state = ray.get(self._actor.poll.remote(self.owner, self._after, self._acked), timeout=10.0)
            except ray.exceptions.ActorUnavailableError:
                failures += 1  # transient (a network blip): try again for a few seconds
                if failures < 20:
                    time.sleep(0.25)
                    continue
                self._lose("unavailable")
                return
            except (ray.exceptions.RayError, TimeoutError) as exc:
                if self._stopped.is_set():
                    return
                if isinstance(exc, ray.exceptions.GetTimeoutError) and failures < 3:
                    failures += 1
                    continue
                self._lose(repr(exc))
                return
            failures = 0
            events = state.pop("events")
            self._take_state(state)
            for seq, kind, payload in events:
                self._after = seq
                self._lane.submit(lambda seq=seq, kind=kind, payload=payload: self._deliver(seq, kind, payload))
            if not events:
                self._empty_poll_at = began

    def _deliver(self, seq: int, kind: str, payload: Any) -> None:
        if kind == "ticks":
            try:
                if self.on_ticks is not None:
                    self.on_ticks(payload)
            except Exception as exc:  # noqa: BLE001 - reported on the dashboard
                self._local_error = f"saving ticks failed: {exc!r}"
        elif kind == "trial_end":
            saved = True
            try:
                if self.on_trial_end is not None:
                    self.on_trial_end(payload)
            except Exception as exc:  # noqa: BLE001 - reported on the HUD and the dashboard
                saved = False
                self._local_error = f"saving trial {payload.key!r} failed: {exc!r}"
            self._fire("delivered", payload.number, saved)
        self._acked = max(self._acked, seq)

    def _lose(self, why: str) -> None:
        if self._lost:
            return
        self._lost = True
        self._local_error = f"the live session's node was lost ({why})"
        log.warning("live session %s lost: %s", self.session_id, why)
        if self._actor is not None:
            _kill(self._actor)  # frees its name at once for the session that replaces it
        if self.on_lost is not None:
            self._lane.submit(lambda: self.on_lost(self))

    # ---- calls -----------------------------------------------------------------------------------

    def _fire(self, method: str, *args: Any) -> None:
        """Call ``method`` on the actor without waiting (input, confirmations)."""
        actor = self._actor
        if actor is None or self._lost:
            return
        try:
            getattr(actor, method).remote(*args)
        except ray.exceptions.RayError:
            pass  # the actor is gone: the poller notices and reports it

    def _send_input(self, command: Command, received_at: float) -> None:
        packed = (command.axes, command.gripper, bool(command.mode), bool(command.reset), bool(command.start))
        self._fire("submit", self.owner, next(self._input_seq), packed, received_at, time.monotonic(), self.boot_id)

    def _get(self, ref, timeout_s: float = CALL_TIMEOUT_S):
        try:
            return ray.get(ref, timeout=timeout_s)
        except ray.exceptions.RayActorError as exc:
            self._lose(repr(exc))
            raise LiveSessionError(f"the live session {self.session_id!r} was lost") from None
        except ray.exceptions.GetTimeoutError:
            raise LiveSessionError(f"the live session {self.session_id!r} did not answer") from None

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        ok, value, snapshot = self._get(self._running_actor().call.remote(name, args, kwargs))
        self._snapshot = snapshot
        if not ok:
            raise value
        return value

    def load(self, spec: TrialSpec) -> None:
        self._call("load", spec)
        self._spec = spec
        self._scene_info = self._call("describe")["scene_info"]

    def connect(self) -> None:
        actor = self._running_actor()
        self._connections += 1
        self.input.clear()
        self._snapshot = self._get(actor.connect.remote(self.owner))

    def disconnect(self) -> None:
        self._connections = max(0, self._connections - 1)
        if self._connections == 0:
            self.input.clear()
        if self._actor is None or self._lost:
            return
        try:
            self._snapshot = self._get(self._actor.disconnect.remote(self.owner))
        except LiveSessionError:
            pass

    def claim_input(self) -> bool:
        if self._actor is None or self._lost:
            return False
        try:
            interrupted, self._snapshot = self._get(self._actor.claim_input.remote(self.owner))
        except LiveSessionError:
            return False
        return bool(interrupted)

    @property
    def input_elsewhere(self) -> bool:
        """Whether the participant's input connected to the session through another web server
        after this one's (a second window): this web server's input sockets should close."""
        return self._connections > 0 and self._input_owner not in (None, self.owner)

    @property
    def connected(self) -> bool:
        """Whether a participant's input is connected to the session, on any web server."""
        return self._connections > 0 or self._remote_connections > 0

    # ---- the viewer ------------------------------------------------------------------------------

    async def serve_viewer(self, websocket) -> None:
        """Relay an authorised browser viewer websocket through the actor to its viser server."""
        from server.live.proxy import pump_viewer, viser_subprotocol

        actor = self._actor
        protocol = viser_subprotocol(websocket)
        link = uuid.uuid4().hex
        try:
            opened = actor is not None and not self._lost and await actor.viewer_open.remote(link, protocol)
        except ray.exceptions.RayError:
            opened = False
        if not opened:
            await websocket.close(code=1011, reason="viewer unavailable")
            return
        await websocket.accept(subprotocol=protocol)

        async def frames():
            while True:
                batch = await actor.viewer_recv.remote(link, 1.0)
                if batch is None:
                    return
                for frame in batch:
                    yield frame

        async def send(data: bytes) -> None:
            actor.viewer_send.remote(link, data)  # in order, not waited for

        try:
            await pump_viewer(websocket, send, frames(), errors=(ray.exceptions.RayError,))
        finally:
            with contextlib.suppress(ray.exceptions.RayError):
                actor.viewer_close.remote(link)


def _kill(actor) -> None:  # noqa: ANN001 (an actor handle)
    try:
        ray.kill(actor, no_restart=True)
    except (ray.exceptions.RayError, ValueError):
        pass  # gone already


def join_cluster(address: str) -> Callable[[], None] | None:
    """Join the Ray cluster at ``address`` for the web server's sessions (``auto``, ``local``,
    ``HOST:PORT`` or ``ray://HOST:PORT``); returns the call that leaves it again, or None when this
    process had joined one already (a test's cluster), which it then keeps.

    Raises:
        ConfigError: The cluster cannot be reached.
    """
    from server.cluster.executor import connect

    if ray.is_initialized():
        return None
    connect(address.strip())
    return ray.shutdown


def session_exists(key: str, namespace: str = NAMESPACE) -> bool:
    """Whether the session actor for ``key`` is alive on the cluster this process joined."""
    try:
        ray.get_actor(actor_name(key, namespace), namespace=namespace)
    except ValueError:
        return False
    return True


__all__ = ["NAMESPACE", "RaySession", "SessionActor", "actor_name", "join_cluster", "session_exists"]
