"""One participant's live teleoperation session: a scene, a control loop and a thread that paces it.

Lifecycle (all methods are thread-safe; the web server calls them from its event loop):

1. ``LiveSession(session_id, ...)`` then :meth:`start` starts the simulation thread and the viser
   server (bound to 127.0.0.1 on a free port).
2. :meth:`load` puts a trial's scene and action map in place (:class:`TrialSpec`); the arm holds
   still at home.
3. :meth:`connect` when the participant's input websocket opens, :meth:`disconnect` when it closes.
   Input goes to :attr:`input` (an :class:`~server.live.input.InputChannel`).
4. The participant's start button (or :meth:`start_trial`) begins the trial, only while connected.
   The trial ends by success or time limit (the loop decides, on simulated time), by the
   participant's start button, by the experimenter (:meth:`abort_trial`) or by the participant
   going away: a disconnect, or no input for ``interrupt_after_s`` while the trial runs. The last
   two are *interruptions*: the result is kept, flagged, and the step is repeated.
5. Each finished trial is handed to ``on_trial_end`` as a :class:`TrialResult`, on a worker thread
   (so persisting it never delays a tick).
6. :meth:`stop` ends the thread and the viser server.

The thread ticks at ``rate_hz`` (100 Hz) against the wall clock, sleeping between ticks. When it
falls behind it catches up on the schedule (up to ``max_catch_up`` ticks, then it skips ahead and
counts the lost ticks as missed), so the simulated clock keeps to the wall clock. Every
``stream_every``-th tick (33 Hz by default) the moving geoms' poses go to the viewers, and at once
on the tick that first acts on a move from rest or a button press (so the response to input is
never held back for a frame).
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from models import make_action_map
from models.base import ActionMap
from server.control.loop import Command, ControlLoop, LoopConfig, TickLog
from server.control.pacing import TickScheduler
from server.errors import TeleopStudyError
from server.live.input import InputChannel
from server.live.streaming import SceneStreamer, StreamStats
from server.sim.scene import Scene

SessionState = Literal["idle", "ready", "running", "ended"]
Interruption = Literal["disconnect", "input_lost", "experimenter", "server_stop"]


class LiveSessionError(TeleopStudyError):
    """A live session was asked for something it cannot do in its current state."""


@dataclass(frozen=True)
class TrialSpec:
    """What a trial runs. Everything except ``label`` stays on the server.

    Attributes:
        key: The participant's step key (``b1.c2.test.1``) or any unique name.
        task: Registered task name.
        robot: Registered robot name; None for the task's default.
        map: Registered action map name.
        config: The map's config fields.
        checkpoint: Trained weights of a learned map, or None.
        time_limit_s: Trial time limit in [s]; None for the task's.
        allow_reset: Whether the reset button works.
        label: The neutral label shown to the participant ("Interface A").
        seed: Seeds the scene's first episode (and through it every reset).
        record_demo: Keep (state, commanded velocity) tuples for a demonstration episode.
    """

    key: str
    task: str
    map: str
    robot: str | None = None
    config: dict[str, Any] | None = None
    checkpoint: str | None = None
    time_limit_s: float | None = None
    allow_reset: bool = True
    label: str = ""
    seed: int = 0
    record_demo: bool = False


@dataclass
class TrialResult:
    """A finished (or interrupted) trial, as the loop recorded it.

    Attributes:
        key: The spec's key.
        spec: The spec that ran.
        end_reason: ``success``, ``timeout``, ``participant`` or ``aborted``.
        interruption: Why an ``aborted`` trial stopped (``disconnect``, ``input_lost``,
            ``experimenter``, ``server_stop``), else None.
        success: The task's success predicate held.
        outcome: The task's outcome label.
        duration_s: Trial time at the end, in [s].
        subtasks: Subtask name -> reached.
        metrics: The task's metrics at the end.
        events: Loop events, dicts {t, kind, detail}.
        ticks: The tick log, one array per column (see ``server.control.loop.TickLog``).
        mode_labels: HUD names of the map's modes.
        started_at: Wall-clock start, in [s] since the epoch.
        ended_at: Wall-clock end, in [s] since the epoch.
        demo: For ``record_demo`` specs, the episode arrays ``t``, ``q``, ``qdot``, ``gripper``,
            ``ee_pos`` (see ``server.sim.demos``), else None.
        number: The session's count of results so far, this one included (1, 2, ...).
        timing: The simulation thread's pacing over the trial (None for a trial not run live):
            ``ticks`` run, ``missed_ticks`` (finished after their deadline), ``skipped_ticks``
            (dropped to catch up), ``wall_s``, ``real_time_factor`` (trial time over wall time),
            ``rate_hz``, ``input_to_pose_ms`` (each move from rest: message received to the
            first pose frame pushed with it) and ``missed_at_s`` (the trial time of each missed
            tick, the first 500).
    """

    key: str
    spec: TrialSpec
    end_reason: str
    interruption: Interruption | None
    success: bool
    outcome: str
    duration_s: float
    subtasks: dict[str, bool]
    metrics: dict[str, float]
    events: list[dict[str, Any]]
    ticks: dict[str, np.ndarray]
    mode_labels: list[str]
    started_at: float
    ended_at: float
    demo: dict[str, np.ndarray] | None = None
    number: int = 0
    timing: dict[str, Any] | None = None

    @property
    def interrupted(self) -> bool:
        return self.interruption is not None

    @classmethod
    def from_loop(
        cls,
        spec: TrialSpec,
        loop: ControlLoop,
        *,
        interruption: Interruption | None,
        mode_labels: list[str],
        started_at: float,
        ticks: dict[str, np.ndarray],
        demo: dict[str, np.ndarray] | None = None,
        number: int = 0,
        timing: dict[str, Any] | None = None,
    ) -> TrialResult:
        """The result of the trial that ``loop`` has just ended (its status and events as they stand)."""
        status = loop.status
        return cls(
            key=spec.key,
            spec=spec,
            end_reason=status.end_reason or "aborted",
            interruption=interruption,
            success=bool(status.success) and interruption is None,
            outcome=status.outcome,
            duration_s=float(status.trial_time_s),
            subtasks=dict(status.subtasks),
            metrics=dict(status.metrics),
            events=[e.as_dict() for e in loop.events],
            ticks=ticks,
            mode_labels=mode_labels,
            started_at=started_at,
            ended_at=time.time(),
            demo=demo,
            number=number,
            timing=timing,
        )


@dataclass(frozen=True)
class SceneInfo:
    """What callers outside the simulation need of the loaded scene.

    Attributes:
        robot_name: Registered robot name.
        joint_names: The arm's joints, in order.
        q_home: The arm's home configuration in [rad], shape (n,).
    """

    robot_name: str
    joint_names: list[str]
    q_home: np.ndarray


@dataclass
class TimingStats:
    """The simulation thread's pacing record since :meth:`LiveSession.start` (or the last reset)."""

    ticks: int = 0
    missed: int = 0
    skipped: int = 0
    active_wall_s: float = 0.0
    segment_start: float | None = None
    tick_total_s: float = 0.0
    tick_max_s: float = 0.0
    lateness_max_s: float = 0.0
    tick_samples: list[float] = field(default_factory=list)
    keep_samples: bool = False

    def reset(self, now: float) -> None:
        self.ticks = self.missed = self.skipped = 0
        self.active_wall_s = 0.0
        self.segment_start = None
        self.tick_total_s = self.tick_max_s = self.lateness_max_s = 0.0
        self.tick_samples = []

    def wall_s(self, now: float) -> float:
        """Wall time spent ticking (idle spells excluded), in [s]."""
        current = 0.0 if self.segment_start is None else now - self.segment_start
        return self.active_wall_s + current

    def real_time_factor(self, tick_s: float, now: float) -> float:
        """Simulated time over wall time while ticking (1.0 when on schedule)."""
        wall = self.wall_s(now)
        return self.ticks * tick_s / wall if wall > 0 else math.nan


def build_action_map(spec: TrialSpec, robot: str) -> ActionMap:
    """The spec's action map for ``robot``: a registered map built from its config, or a learned
    map loaded from its checkpoint (the config's fields then override what the checkpoint allows,
    such as the number of modes). The numpy backend runs the learned maps: no torch on the tick."""
    if spec.checkpoint is None:
        return make_action_map(spec.map, robot, spec.config)
    from models import load_action_map

    action_map = load_action_map(spec.checkpoint, robot=robot, overrides=dict(spec.config or {}) or None)
    if action_map.name != spec.map:
        raise LiveSessionError(
            f"checkpoint {spec.checkpoint!r} holds a {action_map.name!r} map, but the trial asks for {spec.map!r}"
        )
    return action_map


class _Prepared:
    """A loaded trial: its scene, map, loop and per-trial bookkeeping."""

    def __init__(self, spec: TrialSpec, rate_hz: float) -> None:
        self.spec = spec
        self.scene = Scene(spec.task, spec.robot)
        self.action_map = build_action_map(spec, self.scene.robot_name)
        config = LoopConfig(rate_hz=rate_hz, time_limit_s=spec.time_limit_s)
        self.loop = ControlLoop(self.scene, self.action_map, config=config, seed=spec.seed)
        # A learned map's own mode names ("PC 1-2") would tell a participant which map they use;
        # they see neutral numbers instead. The engineered maps' names ("x-y") say what the stick does.
        if spec.checkpoint is None:
            self.mode_labels = list(self.action_map.mode_labels())
        else:
            self.mode_labels = [f"mode {i + 1}" for i in range(self.action_map.n_modes)]
        self.started_at: float | None = None
        self.started_monotonic: float | None = None
        #: How the last attempt on this load ended (for the HUD), or None.
        self.last_end: dict[str, Any] | None = None
        self.result: TrialResult | None = None
        self.demo_rows: list[np.ndarray] = []
        #: The session's (ticks, missed, skipped, perf_counter) when the running attempt started.
        self.timing_start: tuple[int, int, int, float] | None = None
        #: Input-to-pose latencies of the running attempt, in [s].
        self.latencies: list[float] = []
        #: Trial times [s] of the running attempt's ticks that missed their deadline (the first 500).
        self.missed_at: list[float] = []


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
        start_button: The input's start button starts and ends trials here. A web server that must
            record a trial before it starts turns this off and calls :meth:`start_trial` itself.
        confirm_delivery: The HUD shows a result as saved only once :meth:`mark_delivered` says so
            (for a session whose ``on_trial_end`` only forwards results to another process).
        observe: The snapshot carries the ``observation`` a simulated participant acts on (the
            arm's joint positions and the episode's seed); off for a person's session.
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
        start_button: bool = True,
        confirm_delivery: bool = False,
        observe: bool = False,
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
        self.start_button = start_button
        self.confirm_delivery = confirm_delivery
        self.observe = observe
        self.input = InputChannel(watchdog_s=watchdog_s)
        self.timing = TimingStats()
        self.streamer: SceneStreamer | None = None
        self.viewer_port: int | None = None
        self._lock = threading.RLock()
        self._prepared: _Prepared | None = None
        self._connections = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._snapshot: dict[str, Any] = {"state": "idle"}
        self._tick_in_session = 0
        self._result_count = 0
        self.last_error: str | None = None
        #: Wall time [s, perf_counter] at which the last pose frame was pushed.
        self.last_push_at: float | None = None
        #: Input-to-pose latencies in [s]: from receiving a message that moves the stick off rest
        #: to pushing the first pose frame computed with it (the last 1000).
        self.latencies: collections.deque[float] = collections.deque(maxlen=1000)
        self._move_received_at: float | None = None
        self.on_push: Callable[[LiveSession], None] | None = None

    # ---------------------------------------------------------------------------------------------
    # Lifecycle.

    def start(self) -> None:
        """Start the simulation thread (and the viser server when streaming)."""
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name=f"live-{self.session_id[:8]}", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Interrupt any running trial, stop the thread and the viser server."""
        with self._lock:
            self._interrupt("server_stop")
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        if self.streamer is not None:
            self.streamer.stop()
            self.streamer = None

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def load(self, spec: TrialSpec) -> None:
        """Put ``spec``'s scene and map in place; a running trial is interrupted first.

        Compiling the scene takes tens of milliseconds; it happens outside the tick lock.
        """
        prepared = _Prepared(spec, self.rate_hz)
        with self._lock:
            self._interrupt("experimenter")
            self._prepared = prepared
            if self.stream:
                if self.streamer is None:
                    self.streamer = SceneStreamer(prepared.scene.model, prepared.scene.data)
                    self.viewer_port = self.streamer.start()
                else:
                    self.streamer.rebind(prepared.scene.model, prepared.scene.data)
            self._update_snapshot()
        self._wake.set()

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
        self._wake.set()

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
            prepared.demo_rows = []
            prepared.last_end = None
            timing = self.timing
            prepared.timing_start = (timing.ticks, timing.missed, timing.skipped, time.perf_counter())
            prepared.latencies = []
            prepared.missed_at = []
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

    def _finish(self, prepared: _Prepared, *, interruption: Interruption | None) -> None:
        """Collect the ended trial's result and hand it on; the caller holds the lock."""
        loop = prepared.loop
        status = loop.status
        log = loop.log
        loop.log = TickLog(prepared.scene)  # the finished log goes to the worker whole
        demo = None
        if prepared.spec.record_demo and prepared.demo_rows:
            rows = np.asarray(prepared.demo_rows)
            n = prepared.scene.robot.n_joints
            demo = {
                "t": rows[:, 0],
                "q": rows[:, 1 : 1 + n],
                "qdot": rows[:, 1 + n : 1 + 2 * n],
                "gripper": rows[:, 1 + 2 * n],
                "ee_pos": rows[:, 2 + 2 * n : 5 + 2 * n],
            }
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
        )
        self._result_count += 1
        if interruption is None:
            prepared.result = result  # a finished trial cannot run again; an interrupted one can
        self._update_snapshot(last_result=result)

        def deliver() -> None:
            result.ticks = log.as_dict()
            if self.on_trial_end is not None:
                try:
                    self.on_trial_end(result)
                except Exception as exc:  # noqa: BLE001 - a storage failure must not kill the session
                    self.last_error = f"saving trial {result.key!r} failed: {exc!r}"
                    self.mark_delivered(result.number, saved=False)
                    raise
            if not self.confirm_delivery:
                self.mark_delivered(result.number, saved=True)

        if self.executor is not None:
            self.executor.submit(deliver)
        else:
            deliver()

    def _trial_timing(self, prepared: _Prepared, duration_s: float) -> dict[str, Any] | None:
        """The pacing record of the attempt that just ended (see :attr:`TrialResult.timing`)."""
        if prepared.timing_start is None:
            return None
        ticks, missed, skipped, started = prepared.timing_start
        timing = self.timing
        wall = time.perf_counter() - started
        return {
            "ticks": timing.ticks - ticks,
            "missed_ticks": timing.missed - missed,
            "skipped_ticks": timing.skipped - skipped,
            "wall_s": round(wall, 4),
            "real_time_factor": round(duration_s / wall, 4) if wall > 0 else None,
            "rate_hz": self.rate_hz,
            "input_to_pose_ms": [round(1000.0 * x, 3) for x in prepared.latencies],
            "missed_at_s": list(prepared.missed_at),
        }

    def mark_delivered(self, number: int, *, saved: bool) -> None:
        """Record that result ``number`` was stored (``saved``) or that storing it failed."""
        with self._lock:
            prepared = self._prepared
            last_end = prepared.last_end if prepared is not None else None
            if last_end is not None and last_end["number"] == number:
                prepared.last_end = {**last_end, "saved": saved, "error": not saved}
                self._update_snapshot()

    # ---------------------------------------------------------------------------------------------
    # What the HUD and the dashboard see.

    def snapshot(self) -> dict[str, Any]:
        """The latest HUD state (a fresh dict each call; refreshed every few ticks)."""
        return dict(self._snapshot)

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

    def counters(self) -> dict[str, Any]:
        """The session's running counts, all taken at one instant (for dashboards and benchmarks).

        Keys: ``ticks``, ``missed``, ``skipped``, ``wall_s`` (ticking time, idle spells excluded),
        ``real_time_factor``, ``stream_frames``, ``stream_total_s``, ``viewer_clients``,
        ``watchdog_trips``, ``messages``, ``latencies_s`` (see :attr:`latencies`), ``last_error``.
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
            "latencies_s": list(self.latencies),
            "last_error": self.last_error,
        }

    def arm_q(self) -> np.ndarray | None:
        """The arm's measured joint positions in [rad], or None with nothing loaded."""
        with self._lock:
            prepared = self._prepared
            return None if prepared is None else prepared.scene.arm_q()

    def _update_snapshot(self, last_result: TrialResult | None = None) -> None:
        prepared = self._prepared
        if prepared is None:
            self._snapshot = {"state": "idle", "connected": self.connected}
            return
        status = prepared.loop.status
        if status.trial_active:
            state: SessionState = "running"
        elif prepared.result is not None:
            state = "ended"
        else:
            state = "ready"
        mode = int(prepared.loop.mode)
        snapshot = {
            "state": state,
            "key": prepared.spec.key,
            "label": prepared.spec.label,
            "connected": self.connected,
            "time_left_s": round(
                float(status.time_left_s if status.trial_active else prepared.loop.time_limit_s), 2
            )
            if state != "ended"
            else 0.0,
            "time_limit_s": float(prepared.loop.time_limit_s),
            "trial_time_s": round(float(status.trial_time_s), 2),
            "mode": mode,
            "n_modes": int(prepared.loop.n_modes),
            "mode_label": prepared.mode_labels[mode] if prepared.loop.n_modes > 1 else None,
            "subtasks": [{"name": name, "done": bool(done)} for name, done in status.subtasks.items()]
            if status.subtasks
            else [{"name": name, "done": False} for name in prepared.scene.task.subtask_names],
            "allow_reset": prepared.spec.allow_reset,
            "resets": sum(1 for e in prepared.loop.events if e.kind.startswith("reset")) if status.trial_active else 0,
        }
        if self.observe:
            # What a simulated participant observes in place of the rendered scene: the arm's
            # measured and target joint positions in [rad] and the seed of the current episode.
            snapshot["observation"] = {
                "q": [round(float(v), 5) for v in prepared.scene.arm_q()],
                "q_target": [round(float(v), 5) for v in prepared.loop.q_target],
                "episode_seed": int(prepared.loop.episode_seed),
            }
        if last_result is not None:
            prepared.last_end = {
                "number": last_result.number,
                "key": last_result.key,
                "reason": last_result.end_reason,
                "interrupted": last_result.interrupted,
                "interruption": last_result.interruption,
                "success": last_result.success,
                "outcome": last_result.outcome,
                "saved": False,
                "error": False,
            }
        if prepared.last_end is not None:
            snapshot["last_end"] = dict(prepared.last_end)
        self._snapshot = snapshot

    # ---------------------------------------------------------------------------------------------
    # The simulation thread.

    def _run(self) -> None:
        clock = time.perf_counter
        now = clock()
        timing = self.timing
        timing.reset(now)
        schedule = TickScheduler(self.tick_s, max_catch_up=self.max_catch_up, clock=clock)
        schedule.restart(now)
        while not self._stop.is_set():
            prepared = self._prepared
            if prepared is None or (not self.connected and not prepared.loop.status.trial_active):
                # Nothing to simulate: idle until woken, then restart the schedule.
                if timing.segment_start is not None:
                    timing.active_wall_s += clock() - timing.segment_start
                    timing.segment_start = None
                self._wake.wait(0.1)
                self._wake.clear()
                schedule.restart()
                continue
            if timing.segment_start is None:
                timing.segment_start = schedule.slot_start
            started = clock()
            lateness = started - schedule.slot_start
            try:
                self._tick()
            except Exception as exc:  # noqa: BLE001 - keep the session alive and report it
                self.last_error = f"tick failed: {exc!r}"
                with self._lock:
                    self._interrupt("server_stop")
                    self._prepared = None
                    self._update_snapshot()
                continue
            finished = clock()
            duration = finished - started
            timing.ticks += 1
            timing.tick_total_s += duration
            timing.tick_max_s = max(timing.tick_max_s, duration)
            timing.lateness_max_s = max(timing.lateness_max_s, lateness)
            if timing.keep_samples:
                timing.tick_samples.append(duration)
            pace = schedule.finish(finished)  # sleeps until the next tick is due
            if pace.missed:
                timing.missed += 1
                timing.skipped += pace.skipped
                if prepared.loop.status.trial_active and len(prepared.missed_at) < 500:
                    prepared.missed_at.append(round(prepared.loop.status.trial_time_s, 2))

    def _tick(self) -> None:
        with self._lock:
            prepared = self._prepared
            if prepared is None:
                return
            loop = prepared.loop
            channel = self.input
            now = time.monotonic()
            if self.start_button and channel.take_press("start"):
                if loop.status.trial_active:
                    self.end_trial()
                elif prepared.result is None and self.connected:
                    self.start_trial()
            command = channel.next_command(now)
            # The first tick of a move from rest, and any button press, is streamed at once rather
            # than at the next regular frame: that is the latency a participant feels.
            urgent = bool(command.mode or command.reset)
            if command.axes != (0.0, 0.0) and channel.first_move_at is not None:
                self._move_received_at, channel.first_move_at = channel.first_move_at, None
                urgent = True
            if not prepared.spec.allow_reset and command.reset:
                command = Command(axes=command.axes, gripper=command.gripper, mode=command.mode)
            was_active = loop.status.trial_active
            if prepared.spec.record_demo and was_active:
                q_before = loop.q_target.copy()
            loop.tick(command)
            if prepared.spec.record_demo and was_active and loop.status.trial_active:
                n_events = sum(1 for e in loop.events if e.kind.startswith("reset"))
                if n_events == 0:  # a reset breaks the episode's continuity: record up to it only
                    row = np.concatenate(
                        [
                            [loop.status.trial_time_s],
                            q_before,
                            (loop.q_target - q_before) * self.rate_hz,
                            [command.gripper],
                            prepared.scene.ee_position(),
                        ]
                    )
                    prepared.demo_rows.append(row)
            if was_active and not loop.status.trial_active:
                self._finish(prepared, interruption=None)
            elif loop.status.trial_active:
                # Silence counts from the last message, or from the start if none came since.
                age = channel.sample(now).age_s
                since_start = now - (prepared.started_monotonic or now)
                silence = since_start if age is None else min(age, since_start)
                if silence > self.interrupt_after_s:
                    self._interrupt("input_lost")
            self._tick_in_session += 1
            if self._tick_in_session % 5 == 0:
                self._update_snapshot()
            push = self.streamer is not None and (urgent or self._tick_in_session % self.stream_every == 0)
            if push:
                self.streamer.push()
                self.last_push_at = time.perf_counter()
                if self._move_received_at is not None:
                    latency = time.monotonic() - self._move_received_at
                    self.latencies.append(latency)
                    if loop.status.trial_active:
                        prepared.latencies.append(latency)
                    self._move_received_at = None
        if push and self.on_push is not None:
            self.on_push(self)

    def real_time_factor(self) -> float:
        """Simulated time over wall time while ticking (1.0 when on schedule; skipped ticks lower it)."""
        return self.timing.real_time_factor(self.tick_s, time.perf_counter())
