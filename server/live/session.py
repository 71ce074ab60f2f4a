"""One participant's live teleoperation session: a scene, a control loop and a thread that paces it.

Lifecycle (all methods are thread-safe; the web server calls them from its event loop); the
interface is :class:`~server.live.contract.SessionHandle`:

1. ``LiveSession(session_id, ...)`` then :meth:`start` starts ticking (see below); the first
   :meth:`load` starts the viser server (bound to 127.0.0.1 on a free port).
2. :meth:`load` puts a trial's scene and action map in place (:class:`~server.live.trial.TrialSpec`);
   the arm holds still at home.
3. :meth:`connect` when the participant's input websocket opens, :meth:`disconnect` when it closes.
   Input goes to :attr:`input` (an :class:`~server.live.input.InputChannel`).
4. :meth:`start_trial` begins the trial, only while connected (the participant's start button is
   the web's input pump's: :mod:`server.web.input_pump`). The trial ends by success or time limit
   (the loop decides, on simulated time), by :meth:`end_trial` (the start button again), by the
   experimenter (:meth:`abort_trial`) or by the participant going away: a disconnect, or no input
   for ``interrupt_after_s`` while the trial runs. The last two are *interruptions*: the result is
   kept, flagged, and the step is repeated.
5. Each finished trial is handed to ``on_trial_end`` as a :class:`~server.live.trial.TrialResult`,
   on a worker thread (so persisting it never delays a tick).
6. :meth:`stop` stops ticking and ends the viser server.

Its ticker (:mod:`server.live.ticker`: a thread of its own, or one that a process hosting several
sessions shares) ticks it at ``rate_hz`` (100 Hz) against the wall clock, sleeping between ticks.
When it falls behind it catches up on the schedule (up to ``max_catch_up`` ticks, then it skips
ahead and counts the lost ticks as missed), so the simulated clock keeps to the wall clock. Every
``stream_every``-th tick (33 Hz by default) the moving geoms' poses go to the viewers, and at once
on the tick that first acts on a move from rest or a button press (so the response to input is
never held back for a frame).

Beside this module: the HUD state (:mod:`server.live.snapshot`), the pacing counters
(:mod:`server.live.pacing`), input-to-pose latency (:mod:`server.live.latency`), demonstration
rows (:mod:`server.live.recording`) and the loaded trial (:mod:`server.live.loaded`).
"""

from __future__ import annotations

import collections
import threading
import time
import zlib
from collections.abc import Callable
from concurrent.futures import Executor
from typing import Any

import numpy as np

from server.control.loop import Command, TickLog
from server.live.input import InputChannel
from server.live.latency import LatencyProbe
from server.live.loaded import LoadedTrial
from server.live.measure import thread_cpu_s
from server.live.pacing import TimingStats, attempt_timing
from server.live.recording import DemoTrace
from server.live.snapshot import IDLE, SessionSnapshot, TrialEnd, trial_snapshot
from server.live.streaming import SceneStreamer, StreamStats
from server.live.ticker import SessionTicker
from server.live.delivery import SerialLane
from server.live.trial import Interruption, LiveSessionError, SceneInfo, TickChunk, TrialResult, TrialSpec
from server.sim.scene import Scene



class LiveSession:
    """One participant's scene, loop, viewer and input, run by one thread.

    Args:
        session_id: Unique id (the manager's key).
        rate_hz: Tick rate in [Hz].
        stream_every: Stream poses every this many ticks (3 → 33 Hz at 100 Hz); the first tick of
            a move from rest and every button press are streamed at once.
        watchdog_s: Neutral command after this long without valid input, in [s].
        interrupt_after_s: A running trial is interrupted after this long without input, in [s].
        on_trial_end: Called with each :class:`TrialResult`, on ``executor`` when given.
        executor: Runs ``on_trial_end`` (and the tick log's expansion) off the simulation thread;
            without one they run on the thread that ended the trial.
        stream: Start a viser server (False for headless use and tests of the loop alone).
        max_catch_up: Ticks the thread may run back to back to catch up before skipping ahead.
        confirm_delivery: The HUD shows a result as saved only once :meth:`mark_delivered` says so
            (for a session whose ``on_trial_end`` only forwards results to another process).
        observe: The snapshot carries the ``observation`` a simulated participant acts on (the
            arm's joint positions and the episode's seed); off for a person's session.
        on_ticks: Called with each :class:`TickChunk` of a running trial, every ``flush_every_s``
            of trial time, in order with ``on_trial_end`` (whose result then holds only the ticks
            after the last chunk). None keeps every tick for the result.
        flush_every_s: Trial time between tick chunks, in [s].
        ticker: The :class:`~server.live.ticker.SessionTicker` that ticks this session along with
            others (a process hosting several sessions shares one); None: a thread of its own.
        realtime_priority: ``SCHED_FIFO`` priority of its own ticker's thread (1-99; its viewer's
            event loop gets one less), or 0 for the normal policy (a shared ticker has its own;
            see :mod:`server.live.ticker`).
    """

    def __init__(
        self,
        session_id: str,
        *,
        rate_hz: float = 100.0,
        stream_every: int = 3,
        watchdog_s: float = 0.1,
        interrupt_after_s: float = 3.0,
        on_trial_end: Callable[[TrialResult], None] | None = None,
        executor: Executor | None = None,
        stream: bool = True,
        max_catch_up: int = 5,
        confirm_delivery: bool = False,
        observe: bool = False,
        on_ticks: Callable[[TickChunk], None] | None = None,
        flush_every_s: float = 1.0,
        ticker: SessionTicker | None = None,
        realtime_priority: int = 0,
    ) -> None:
        self.session_id = session_id
        self.rate_hz = float(rate_hz)
        self.tick_s = 1.0 / self.rate_hz
        self.stream_every = int(stream_every)
        self.interrupt_after_s = float(interrupt_after_s)
        self.on_trial_end = on_trial_end
        self.executor = executor
        self.stream = stream
        self.max_catch_up = int(max_catch_up)
        self.confirm_delivery = confirm_delivery
        self.observe = observe
        self.on_ticks = on_ticks
        self.flush_ticks = max(1, round(flush_every_s * self.rate_hz))
        # An attempt's first chunk is this many ticks short of ``flush_ticks``, a fixed amount per
        # session: sessions whose trials started together do not hand on their chunks together.
        self._flush_phase = zlib.crc32(session_id.encode()) % self.flush_ticks
        # Chunks and results go out one after another, even on a pool shared with other sessions.
        self._lane = SerialLane(executor) if executor is not None else None
        self.input = InputChannel(watchdog_s=watchdog_s)
        self.timing = TimingStats()
        self.streamer: SceneStreamer | None = None
        self.viewer_port: int | None = None
        self._lock = threading.RLock()
        self._prepared: LoadedTrial | None = None
        self._connections = 0
        self._ticker = ticker
        self._own_ticker = ticker is None
        self.realtime_priority = int(realtime_priority)
        self._ticking = False
        self._snapshot: SessionSnapshot = IDLE
        self._tick_in_session = 0
        self._result_count = 0
        self.last_error: str | None = None
        #: Wall time [s, perf_counter] at which the last pose frame was pushed.
        self.last_push_at: float | None = None
        self._latency = LatencyProbe()
        self.on_push: Callable[[LiveSession], None] | None = None
        #: Wall-clock times [s] of the last ticks that missed their deadline (for the benchmarks).
        self._missed_at_wall: collections.deque[float] = collections.deque(maxlen=2000)

    # ---------------------------------------------------------------------------------------------
    # Lifecycle.

    def start(self) -> None:
        """Start ticking: on a thread of its own, or on the shared ticker the session was given."""
        if self._ticking:
            return
        if self._ticker is None:
            self._ticker = SessionTicker(self.tick_s, max_catch_up=self.max_catch_up,
                                         name=f"live-{self.session_id[:8]}",
                                         realtime_priority=self.realtime_priority)
        self.timing.reset(time.perf_counter())
        self._ticking = True
        self._ticker.add(self)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Interrupt any running trial, stop ticking (the thread, unless shared) and the viser server."""
        with self._lock:
            self._interrupt("server_stop")
            self._ticking = False
        if self._ticker is not None:
            self._ticker.remove(self)
            if self._own_ticker:
                self._ticker.stop(timeout_s)
                self._ticker = None
        with self._lock:  # a tick under way on a shared ticker finishes first
            streamer, self.streamer = self.streamer, None
        if streamer is not None:
            streamer.stop()

    @property
    def alive(self) -> bool:
        return self._ticking and self._ticker is not None and self._ticker.alive

    def _wake(self) -> None:
        """Tell the ticker there may be something to tick."""
        ticker = self._ticker
        if ticker is not None:
            ticker.wake()

    def load(self, spec: TrialSpec) -> None:
        """Put ``spec``'s scene and map in place; a running trial is interrupted first.

        Compiling the scene takes tens of milliseconds; it happens outside the tick lock.
        """
        prepared = LoadedTrial(spec, self.rate_hz)
        with self._lock:
            self._interrupt("experimenter")
            self._prepared = prepared
            if self.stream:
                if self.streamer is None:
                    # The viewer's loop one priority below the ticker: a due tick comes first,
                    # then the frames, then every normal thread.
                    self.streamer = SceneStreamer(prepared.scene.model, prepared.scene.data,
                                                  realtime_priority=max(0, self.realtime_priority - 1))
                    self.viewer_port = self.streamer.start()
                else:
                    self.streamer.rebind(prepared.scene.model, prepared.scene.data)
            self._update_snapshot()
        self._wake()

    def unload(self) -> None:
        """Drop the loaded trial (interrupting it if it runs); the viewer shows an empty scene."""
        with self._lock:
            self._interrupt("experimenter")
            self._prepared = None
            if self.streamer is not None:
                self.streamer.clear()
            self._update_snapshot()

    @property
    def scene(self) -> Scene | None:
        """The loaded trial's scene (read-only use: the simulation thread owns its state)."""
        prepared = self._prepared
        return None if prepared is None else prepared.scene

    @property
    def spec(self) -> TrialSpec | None:
        prepared = self._prepared
        return None if prepared is None else prepared.spec

    # ---------------------------------------------------------------------------------------------
    # Participant presence.

    def connect(self) -> None:
        """A participant input connection opened."""
        with self._lock:
            self._connections += 1
            self.input.clear()
        self._wake()

    def disconnect(self) -> None:
        """A participant input connection closed; with none left a running trial is interrupted."""
        with self._lock:
            self._connections = max(0, self._connections - 1)
            if self._connections == 0:
                self._interrupt("disconnect")
                self.input.clear()
            self._update_snapshot()

    @property
    def connected(self) -> bool:
        return self._connections > 0

    def claim_input(self) -> bool:
        """The newest input connection takes over: a running trial (which ran under an earlier
        connection) is interrupted; True if one was."""
        return self.interrupt_trial("disconnect")

    # ---------------------------------------------------------------------------------------------
    # Trial control.

    def start_trial(self) -> None:
        """Begin the loaded trial; refused without a connected participant or a loaded trial."""
        with self._lock:
            prepared = self._prepared
            if prepared is None:
                raise LiveSessionError("no trial is loaded")
            if not self.connected:
                raise LiveSessionError("a trial cannot start without a connected participant")
            if prepared.result is not None:
                raise LiveSessionError(f"trial {prepared.spec.key!r} has already ended")
            if prepared.loop.status.trial_active:
                return
            prepared.loop.reset_episode(voluntary=False)  # every trial starts from a fresh scene
            prepared.loop.start_trial()
            prepared.started_at = time.time()
            prepared.started_monotonic = time.monotonic()
            prepared.demo = DemoTrace()
            prepared.last_end = None
            timing = self.timing
            prepared.timing_start = (timing.ticks, timing.missed, timing.skipped, time.perf_counter())
            prepared.latencies = []
            prepared.missed_at = []
            prepared.flushed_ticks = prepared.flushed_batches = 0
            self._update_snapshot()

    def abort_trial(self) -> None:
        """End the running trial as ``aborted`` by the experimenter (a finished step, not repeated)."""
        with self._lock:
            prepared = self._prepared
            if prepared is None or not prepared.loop.status.trial_active:
                raise LiveSessionError("no trial is running")
            prepared.loop.end_trial("aborted")
            self._finish(prepared, interruption=None)

    def end_trial(self) -> None:
        """End the running trial at the participant's request (their start/end button)."""
        with self._lock:
            prepared = self._prepared
            if prepared is None or not prepared.loop.status.trial_active:
                raise LiveSessionError("no trial is running")
            prepared.loop.end_trial("participant")
            self._finish(prepared, interruption=None)

    def reset_episode(self) -> None:
        """Reset the scene (counts as a voluntary reset when a trial runs)."""
        with self._lock:
            prepared = self._prepared
            if prepared is None:
                raise LiveSessionError("no trial is loaded")
            prepared.loop.reset_episode(voluntary=True, reason="experimenter")
            self._update_snapshot()

    def interrupt_trial(self, why: Interruption) -> bool:
        """End a running trial as interrupted (it is kept, flagged, and repeated). True if one ran."""
        with self._lock:
            return self._interrupt(why)

    def _interrupt(self, why: Interruption) -> bool:
        """End a running trial as interrupted; the caller holds the lock. True if one ran."""
        prepared = self._prepared
        if prepared is None or not prepared.loop.status.trial_active:
            return False
        prepared.loop.end_trial("aborted")
        self._finish(prepared, interruption=why)
        return True

    def _finish(self, prepared: LoadedTrial, *, interruption: Interruption | None) -> None:
        """Collect the ended trial's result and hand it on; the caller holds the lock."""
        loop = prepared.loop
        status = loop.status
        log = loop.log
        loop.log = TickLog(prepared.scene)  # the finished log goes to the worker whole
        flushed = prepared.flushed_ticks  # those went out as chunks already
        demo = prepared.demo.episode(prepared.scene.robot.n_joints) if prepared.spec.record_demo else None
        result = TrialResult.from_loop(
            prepared.spec,
            loop,
            interruption=interruption,
            mode_labels=prepared.mode_labels,
            started_at=prepared.started_at or time.time(),
            ticks={},
            demo=demo,
            number=self._result_count + 1,
            timing=self._trial_timing(prepared, float(status.trial_time_s)),
            first_tick_batch=prepared.flushed_batches,
        )
        self._result_count += 1
        if interruption is None:
            prepared.result = result  # a finished trial cannot run again; an interrupted one can
        self._update_snapshot(last_result=result)

        def deliver() -> None:
            result.ticks = log.as_dict(start=flushed)
            if self.on_trial_end is not None:
                try:
                    self.on_trial_end(result)
                except Exception as exc:  # noqa: BLE001 - a storage failure must not kill the session
                    self.last_error = f"saving trial {result.key!r} failed: {exc!r}"
                    self.mark_delivered(result.number, saved=False)
                    raise
            if not self.confirm_delivery:
                self.mark_delivered(result.number, saved=True)

        self._hand_on(deliver)

    def _hand_on(self, delivery: Callable[[], None]) -> None:
        """Run ``delivery`` in order after the earlier ones, off this thread when there is an executor."""
        if self._lane is not None:
            self._lane.submit(delivery)
        else:
            delivery()

    def _flush_ticks(self, prepared: LoadedTrial) -> None:
        """Hand on the running trial's ticks as a chunk once ``flush_ticks`` have gathered (and the
        ticker lets this session, one a round: :meth:`SessionTicker.take_flush`); the caller holds
        the lock. The rows are copied here and expanded on the delivery's thread."""
        log = prepared.loop.log
        due = self.flush_ticks - (self._flush_phase if prepared.flushed_batches == 0 else 0)
        if self.on_ticks is None or len(log) - prepared.flushed_ticks < due:
            return
        if not self._ticker.take_flush():  # another session of the round did: next round
            return
        raw = log.raw(prepared.flushed_ticks)
        seq = prepared.flushed_batches
        prepared.flushed_ticks += len(raw)
        prepared.flushed_batches += 1
        on_ticks = self.on_ticks

        def deliver() -> None:
            try:
                on_ticks(TickChunk(seq=seq, ticks=log.columns_of(raw)))
            except Exception as exc:  # noqa: BLE001 - a storage failure must not kill the session
                self.last_error = f"saving ticks of trial {prepared.spec.key!r} failed: {exc!r}"

        self._hand_on(deliver)

    def _trial_timing(self, prepared: LoadedTrial, duration_s: float) -> dict[str, Any] | None:
        """The pacing record of the attempt that just ended (see :attr:`TrialResult.timing`)."""
        if prepared.timing_start is None:
            return None
        return attempt_timing(
            self.timing, prepared.timing_start, duration_s=duration_s, rate_hz=self.rate_hz,
            latencies_s=prepared.latencies, missed_at_s=prepared.missed_at,
        )

    def mark_delivered(self, number: int, *, saved: bool) -> None:
        """Record that result ``number`` was stored (``saved``) or that storing it failed."""
        with self._lock:
            prepared = self._prepared
            last_end = prepared.last_end if prepared is not None else None
            if last_end is not None and last_end.number == number:
                prepared.last_end = last_end.delivered(saved=saved)
                self._update_snapshot()

    # ---------------------------------------------------------------------------------------------
    # What the HUD and the dashboard see.

    def snapshot(self) -> SessionSnapshot:
        """The latest HUD state (immutable; refreshed every few ticks)."""
        return self._snapshot

    def scene_info(self) -> SceneInfo | None:
        """The loaded scene's robot, or None with nothing loaded."""
        scene = self.scene
        if scene is None:
            return None
        return SceneInfo(scene.robot_name, list(scene.robot.joint_names), np.asarray(scene.robot.q_home, dtype=float))

    def describe(self) -> dict[str, Any]:
        """The viewer's port and the scene's robot (what a handle in another process caches)."""
        return {"viewer_port": self.viewer_port, "scene_info": self.scene_info()}

    def viewer_clients(self) -> int:
        """Viewers connected to the scene (each counts once it has reported its camera)."""
        return 0 if self.streamer is None else self.streamer.client_count()

    def stream_stats(self) -> StreamStats:
        return StreamStats() if self.streamer is None else self.streamer.stats

    async def serve_viewer(self, websocket) -> None:
        """Relay an authorised browser websocket to this session's viser server."""
        from server.live.proxy import relay_viewer

        await relay_viewer(websocket, self.viewer_port)

    def counters(self) -> dict[str, Any]:
        """The session's running counts, all taken at one instant (for dashboards and benchmarks).

        Keys: ``ticks``, ``missed``, ``skipped``, ``wall_s`` (ticking time, idle spells excluded),
        ``real_time_factor``, ``stream_frames``, ``stream_total_s``, ``viewer_clients``,
        ``watchdog_trips``, ``messages``, ``latencies_s`` (see :attr:`latencies`), ``last_error``,
        ``realtime`` (whether its ticker's thread runs under ``SCHED_FIFO``).
        """
        now = time.perf_counter()
        timing, stream = self.timing, self.stream_stats()
        return {
            "ticks": timing.ticks,
            "missed": timing.missed,
            "skipped": timing.skipped,
            "wall_s": timing.wall_s(now),
            "real_time_factor": timing.real_time_factor(self.tick_s, now),
            "stream_frames": stream.frames,
            "stream_total_s": stream.total_s,
            "viewer_clients": self.viewer_clients(),
            "watchdog_trips": self.input.watchdog_trips,
            "messages": self.input.messages,
            "latencies_s": list(self._latency.latencies),
            "last_error": self.last_error,
            "realtime": bool(self._ticker is not None and self._ticker.realtime),
        }

    def thread_cpu_s(self) -> dict[str, float]:
        """CPU time [s] used by each thread of the process this session runs in, by thread name
        (the simulation thread is ``live-`` and the session id's first 8 characters); for the
        benchmarks."""
        return thread_cpu_s()

    def missed_tick_times(self) -> list[float]:
        """Wall-clock times [s since the epoch] at which the last 2000 ticks that missed their
        deadline finished; for the benchmarks (comparable across this machine's processes)."""
        return list(self._missed_at_wall)

    def arm_q(self) -> np.ndarray | None:
        """The arm's measured joint positions in [rad], or None with nothing loaded."""
        with self._lock:
            prepared = self._prepared
            return None if prepared is None else prepared.scene.arm_q()

    @property
    def latencies(self) -> collections.deque[float]:
        """Input-to-pose latencies in [s] (the last 1000; see :mod:`server.live.latency`)."""
        return self._latency.latencies

    def _update_snapshot(self, last_result: TrialResult | None = None) -> None:
        prepared = self._prepared
        if prepared is None:
            self._snapshot = SessionSnapshot(state="idle", connected=self.connected)
            return
        if last_result is not None:
            prepared.last_end = TrialEnd.of(last_result)
        self._snapshot = trial_snapshot(
            prepared.spec, prepared.loop, prepared.scene, prepared.mode_labels, ended=prepared.result is not None,
            connected=self.connected, observe=self.observe, last_end=prepared.last_end,
        )

    # ---------------------------------------------------------------------------------------------
    # The simulation thread.

    def _due(self) -> bool:
        """Whether the ticker should tick this session now (a trial is loaded, and a participant is
        connected or the trial runs)."""
        prepared = self._prepared
        return prepared is not None and (self.connected or prepared.loop.status.trial_active)

    def _pause(self, now: float) -> None:
        """The ticker has nothing to tick here: close the ticking segment (for the real-time factor)."""
        timing = self.timing
        if timing.segment_start is not None:
            timing.active_wall_s += now - timing.segment_start
            timing.segment_start = None

    def _paced_tick(self, slot_start: float, clock: Callable[[], float]) -> float | None:
        """Tick once in the period that began at ``slot_start`` (on ``clock``); the time it
        finished, or None when the tick failed (the trial was interrupted and unloaded)."""
        timing = self.timing
        if timing.segment_start is None:
            timing.segment_start = slot_start
        started = clock()
        try:
            self._tick()
        except Exception as exc:  # noqa: BLE001 - keep the session alive and report it
            self.last_error = f"tick failed: {exc!r}"
            with self._lock:
                self._interrupt("server_stop")
                self._prepared = None
                self._update_snapshot()
            return None
        finished = clock()
        duration = finished - started
        timing.ticks += 1
        timing.tick_total_s += duration
        timing.tick_max_s = max(timing.tick_max_s, duration)
        timing.lateness_max_s = max(timing.lateness_max_s, started - slot_start)
        if timing.keep_samples:
            timing.tick_samples.append(duration)
        return finished

    def _paced(self, *, missed: bool, skipped: int) -> None:
        """Count how the last tick kept its deadline (the ticker's verdict)."""
        if not missed:
            return
        timing = self.timing
        timing.missed += 1
        self._missed_at_wall.append(time.time())
        timing.skipped += skipped
        prepared = self._prepared
        if prepared is not None and prepared.loop.status.trial_active and len(prepared.missed_at) < 500:
            prepared.missed_at.append(round(prepared.loop.status.trial_time_s, 2))

    def _tick(self) -> None:
        with self._lock:
            prepared = self._prepared
            if prepared is None or not self._ticking:  # stopped while its round was under way
                return
            loop = prepared.loop
            channel = self.input
            now = time.monotonic()
            command = channel.next_command(now)
            # The first tick of a move from rest, and any button press, is streamed at once rather
            # than at the next regular frame: that is the latency a participant feels.
            urgent = self._latency.on_command(command, channel) or bool(command.mode or command.reset)
            if not prepared.spec.allow_reset and command.reset:
                command = Command(axes=command.axes, gripper=command.gripper, mode=command.mode)
            was_active = loop.status.trial_active
            if prepared.spec.record_demo and was_active:
                q_before = loop.q_target.copy()
            loop.tick(command)
            if prepared.spec.record_demo and was_active and loop.status.trial_active:
                prepared.demo.record(loop, q_before, command, self.rate_hz)
            if was_active and not loop.status.trial_active:
                self._finish(prepared, interruption=None)
            elif loop.status.trial_active:
                # Silence counts from the last message, or from the start if none came since.
                age = channel.age_s(now)
                since_start = now - (prepared.started_monotonic or now)
                silence = since_start if age is None else min(age, since_start)
                if silence > self.interrupt_after_s:
                    self._interrupt("input_lost")
                else:
                    self._flush_ticks(prepared)
            self._tick_in_session += 1
            if self._tick_in_session % 5 == 0:
                self._update_snapshot()
            push = self.streamer is not None and (urgent or self._tick_in_session % self.stream_every == 0)
            if push:
                self.streamer.push()
                self.last_push_at = time.perf_counter()
                latency = self._latency.on_push()
                if latency is not None and loop.status.trial_active:
                    prepared.latencies.append(latency)
        if push and self.on_push is not None:
            self.on_push(self)

    def real_time_factor(self) -> float:
        """Simulated time over wall time while ticking (1.0 when on schedule; skipped ticks lower it)."""
        return self.timing.real_time_factor(self.tick_s, time.perf_counter())
