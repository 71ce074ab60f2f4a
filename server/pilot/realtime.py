"""Pilot a protocol with simulated participants against a running server, over the browser's path.

``teleop-study pilot PROTOCOL --realtime`` creates the study and enrols the simulated participants
in the server's database, then runs all of them at once, each as a browser would:

* consent, instructions and surveys are the participant pages' form posts (``POST /p/<token>/...``,
  with the ``Origin`` header the server checks), the answers synthesized by
  :mod:`server.pilot.surveys`;
* a trial opens the scene viewer's websocket (``/p/<token>/viewer``, through the server's proxy to
  the session's viser server) and the input websocket (``/p/<token>/input``), presses start, and
  sends :class:`~server.live.input.InputMessage` JSON at :data:`SEND_RATE_HZ`, the way the trial
  page sends the gamepad, until the trial ends and its result is saved.

The participant model is the headless one (:class:`~server.control.simulated_participant.SimulatedParticipant`);
what it perceives is a :class:`RemoteWorld` built from the input websocket's status messages. For a
simulated participant (and never for a person) the server adds an ``observation`` to them: the
arm's joint positions and the seed of the scene's episode, which stand in for the rendered scene a
person looks at. The map the participant probes is built from the protocol, as the server builds it.

Measured along the way:

* at the server, per trial (``trials.timing``): ticks, ticks that missed their deadline, ticks
  skipped to catch up, the real-time factor, and the input-to-pose latency of every move from
  rest (message received → first pose frame pushed with it);
* at the client: the same latency end to end (message sent → the first viewer frame, received
  through the proxy, in which the scene moved by more than :data:`MOVE_THRESHOLD_M`; a gentle
  first deflection can take one more 30 ms frame to get there), and how late the client's own
  send loop ran (``client_send_lag``: all participants share one event loop, and their
  decisions delay each other's frames).
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import time
import zlib
from collections import defaultdict, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from models.base import ActionMap
from server.control.loop import LoopConfig
from server.kernel.errors import ConfigError, TeleopStudyError
from server.live.measure import load_average, percentiles
from server.control.simulated_participant import ParticipantSkill, SimulatedParticipant
from server.pilot.surveys import TrialSummary, answer_survey_step
from server.protocols import load_protocol
from server.services import participation, runs
from server.sim.kinematics import RobotKinematics
from server.sim.scene import Scene
from server.sim.tasks.base import Waypoint

#: Input messages per second (the trial page sends at least every 30 ms, more on stick changes).
SEND_RATE_HZ = 30.0
#: How old the observation typically is when it arrives, in [s]: the server refreshes it every
#: 50 ms and sends status every 100 ms. The participant's own reaction delay is shortened by this
#: much, since the path already delays what it sees.
OBSERVATION_DELAY_S = 0.1
#: A mode press the status has not confirmed within this time is taken as lost, in [s].
PRESS_CONFIRM_S = 1.0
#: A move counts as from rest after the stick was at rest this long, in [s] (the arm has settled).
REST_BEFORE_PROBE_S = 0.25
#: Viewer positions must change by more than this, in [m], to count as the arm moving.
MOVE_THRESHOLD_M = 5e-5
#: A latency probe not answered by a moving frame within this time is counted as lost, in [s].
PROBE_TIMEOUT_S = 1.0
#: The load summary counts the missed deadlines this close to a trial's start and end, in [s].
EDGE_S = 1.0
#: Most attempts at one trial step (interrupted ones are repeated) before giving up.
MAX_ATTEMPTS = 3


class RealtimePilotError(TeleopStudyError):
    """The realtime pilot could not drive the server (unreachable, busy, or a step that failed)."""


class RemoteWorld:
    """A :class:`~server.control.simulated_participant.TrialWorld` seen through the input websocket's status.

    The participant's own copy of the scene (built from the trial's task and robot) gives the plan
    of each episode, from the episode's seed that the observation carries, and its forward
    kinematics give the end effector from the observed joint positions.

    Mode presses show in the status only after a round trip, so the world counts presses not yet
    confirmed and reports the mode they lead to: a participant does not press again while the HUD
    catches up.

    Args:
        spec: The trial's spec (task, robot, map; its seed is not used: the server's is observed).
        rate_hz: How often the participant is asked for a command, in [Hz].
        clock: Monotonic clock in [s].
    """

    def __init__(self, spec, *, rate_hz: float = SEND_RATE_HZ, clock=time.monotonic) -> None:
        from server.live.loaded import build_action_map

        self.scene = Scene(spec.task, spec.robot)
        self.robot_name = self.scene.robot_name
        self.action_map = build_action_map(spec, self.robot_name)
        self.rate_hz = float(rate_hz)
        self.q_limits = LoopConfig().position_bounds(self.scene.robot)  # the server's loop uses the defaults
        self.velocity_limit = self.scene.robot.velocity_limit
        self.kinematics = RobotKinematics(self.robot_name)
        self._clock = clock
        self._status: dict[str, Any] = {}
        self._observed_mode = 0
        self._unconfirmed: deque[float] = deque()
        self._q = np.asarray(self.scene.robot.q_home, dtype=float)
        self._q_target = self._q.copy()
        self._episode_seed: int | None = None
        self.observations = 0

    def update(self, status: dict[str, Any]) -> None:
        """Take in one status message's ``status`` object."""
        self._status = status
        now = self._clock()
        n_modes = max(1, int(status.get("n_modes") or 1))
        mode = int(status.get("mode") or 0) % n_modes
        if mode != self._observed_mode:
            for _ in range((mode - self._observed_mode) % n_modes):
                if self._unconfirmed:
                    self._unconfirmed.popleft()
            self._observed_mode = mode
        while self._unconfirmed and now - self._unconfirmed[0] > PRESS_CONFIRM_S:
            self._unconfirmed.popleft()
        observation = status.get("observation")
        if observation is not None:
            self._q = np.asarray(observation["q"], dtype=float)
            self._q_target = np.asarray(observation["q_target"], dtype=float)
            self._episode_seed = int(observation["episode_seed"])
            self.observations += 1

    @property
    def observed(self) -> bool:
        """Whether an observation has arrived (the server sends them to simulated participants)."""
        return self._episode_seed is not None

    @property
    def state(self) -> str | None:
        return self._status.get("state")

    @property
    def connected(self) -> bool:
        return bool(self._status.get("connected"))

    @property
    def trial_active(self) -> bool:
        return self._status.get("state") == "running"

    @property
    def time_limit_s(self) -> float | None:
        limit = self._status.get("time_limit_s")
        return None if limit is None else float(limit)

    @property
    def trial_time_s(self) -> float:
        limit, left = self._status.get("time_limit_s"), self._status.get("time_left_s")
        return float(limit - left) if limit is not None and left is not None else 0.0

    @property
    def mode(self) -> int:
        return (self._observed_mode + len(self._unconfirmed)) % max(1, self.action_map.n_modes)

    @property
    def episode_seed(self) -> int:
        return -1 if self._episode_seed is None else self._episode_seed

    def q_target(self) -> np.ndarray:
        return self._q_target.copy()

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.kinematics.ee_pose(self._q)

    def plan(self, rng: np.random.Generator) -> list[Waypoint]:
        self.scene.reset(self.episode_seed)
        return list(self.scene.task.expert_plan(self.scene.data, rng))

    def note_mode_press(self) -> None:
        self._unconfirmed.append(self._clock())

    def probe_map(self) -> ActionMap:
        # The participant's own copy, never the server's: its history is the probes' alone.
        return self.action_map


@dataclass
class TrialRecord:
    """What the client saw of one trial attempt."""

    participant: str
    step_key: str
    end: dict[str, Any] | None = None
    client_latencies_s: list[float] = field(default_factory=list)
    probes: int = 0
    messages_sent: int = 0
    observations: int = 0
    viewer_frames: int = 0
    subgoals_reached: int = 0
    mode_presses: int = 0
    resets: int = 0
    #: How late the client's own send loop woke against its 30 Hz schedule, in [s] (the client's
    #: share of the client-side latency: decisions of all participants share one event loop).
    send_lag_s: list[float] = field(default_factory=list)


@dataclass
class RealtimeReport:
    """What a realtime pilot run did and measured."""

    study_id: int
    study_name: str
    participants: list[str] = field(default_factory=list)
    success_by_condition: dict[str, float] = field(default_factory=dict)
    load: dict[str, Any] = field(default_factory=dict)
    records: list[TrialRecord] = field(default_factory=list)


class _Participant:
    """One simulated participant working through its steps over HTTP and websockets."""

    def __init__(self, pilot: _RealtimePilot, code: str, token: str, participant_id: int, seed: int) -> None:
        self.pilot = pilot
        self.code = code
        self.token = token
        self.participant_id = participant_id
        self.rng = np.random.default_rng([seed, 11])
        self.seed = seed
        self.block_trials: dict[int, list[TrialSummary]] = defaultdict(list)
        self.attempts: dict[str, int] = defaultdict(int)

    async def run(self, http) -> None:
        pilot = self.pilot
        last_key = None
        repeats = 0
        while True:
            view = await asyncio.to_thread(pilot.view, self.participant_id)
            step = view.step
            if step is None:
                return
            repeats = repeats + 1 if step.key == last_key else 0
            last_key = step.key
            if repeats > MAX_ATTEMPTS:
                raise RealtimePilotError(f"{self.code}: step {step.key!r} did not advance after {repeats} tries")
            if step.kind in ("consent", "instructions"):
                form = {"step": step.key}
                if step.kind == "consent":
                    form["agree"] = "yes"
                await self._post(http, step.kind, form)
            elif step.kind == "survey":
                answers = answer_survey_step(step, self.block_trials[step.block_position], self.rng)
                await self._post(http, "survey", {"step": step.key, **{k: str(v) for k, v in answers.items()}})
            else:
                await self._trial(view, step)

    async def _post(self, http, route: str, form: dict[str, str]) -> None:
        response = await http.post(f"/p/{self.token}/{route}", data=form)
        if response.status_code != 303:
            raise RealtimePilotError(
                f"{self.code}: POST /p/<token>/{route} answered {response.status_code}: {response.text[:300]!r}"
            )

    async def _trial(self, view, step) -> None:
        import viser
        import websockets.asyncio.client
        import websockets.exceptions

        pilot = self.pilot
        self.attempts[step.key] += 1
        spec = participation.trial_spec(view, attempt=self.attempts[step.key], checkpoint_dir=pilot.checkpoint_dir)
        world = await asyncio.to_thread(RemoteWorld, spec)
        participant = SimulatedParticipant(
            world, seed=zlib.crc32(f"{self.seed}:{step.key}:{self.attempts[step.key]}".encode()),
            skill=pilot.realtime_skill,
        )
        record = TrialRecord(self.code, step.key)
        pilot.records.append(record)
        ws_base = pilot.server_url.replace("http", "ws", 1)
        headers = {"Origin": pilot.server_url}
        done = asyncio.Event()
        failure: list[str] = []
        probe: dict[str, float | None] = {"sent": None}

        async def receive_status(ws) -> None:
            async for raw in ws:
                message = json.loads(raw)
                if message.get("type") == "error":
                    failure.append(message.get("message", "error"))
                    done.set()
                    return
                if message.get("type") != "status":
                    continue
                status = message["status"]
                world.update(status)
                end = status.get("last_end")
                if end is not None and end.get("key") == step.key and (end.get("saved") or end.get("error")):
                    record.end = end
                    done.set()
                    return
            failure.append(f"the server closed the input connection (code {ws.close_code}: {ws.close_reason or 'no reason'})")
            done.set()

        async def watch_viewer() -> None:
            from server.live.frames import decode_frame, pose_updates

            last: dict[str, np.ndarray] = {}
            async with websockets.asyncio.client.connect(
                f"{ws_base}/p/{self.token}/viewer", subprotocols=[f"viser-v{viser.__version__}"],
                additional_headers=headers, max_size=None, compression=None,
            ) as ws:
                import msgspec

                # viser streams to a client once it has reported its camera, as the browser does.
                await ws.send(msgspec.msgpack.encode({
                    "type": "ViewerCameraMessage", "wxyz": [1, 0, 0, 0], "position": [2, -1, 1],
                    "image_height": 600, "image_width": 800, "fov": 0.9, "near": 0.01, "far": 100.0,
                    "look_at": [0.3, 0, 0.1], "up_direction": [0, 0, 1],
                }))
                async for frame in ws:
                    received = time.perf_counter()
                    record.viewer_frames += 1
                    moved = False
                    for name, props in pose_updates(decode_frame(frame)).items():
                        positions = props.get("batched_positions")
                        if positions is None:
                            continue
                        previous = last.get(name)
                        last[name] = positions.copy()
                        if previous is not None and previous.shape == positions.shape:
                            moved = moved or float(np.abs(positions - previous).max()) > MOVE_THRESHOLD_M
                    sent = probe["sent"]
                    if moved and sent is not None:
                        record.client_latencies_s.append(received - sent)
                        probe["sent"] = None

        async with websockets.asyncio.client.connect(
            f"{ws_base}/p/{self.token}/input", additional_headers=headers
        ) as ws:
            receiver = asyncio.create_task(receive_status(ws))
            viewer = asyncio.create_task(watch_viewer())
            seq = 0

            async def send(command, *, start: bool = False) -> None:
                nonlocal seq
                seq += 1
                await ws.send(json.dumps({
                    "seq": seq, "axes": [round(command.axes[0], 4), round(command.axes[1], 4)],
                    "trigger": round(float(command.gripper), 4),
                    "buttons": {"mode": bool(command.mode), "reset": bool(command.reset), "start": start},
                }))
                record.messages_sent += 1

            from server.control.loop import Command

            period = 1.0 / SEND_RATE_HZ
            next_at = time.perf_counter()
            started_at: float | None = None
            start_pressed_at: float | None = None
            rest_since = time.perf_counter()
            limit = float(spec.time_limit_s or 0.0) or 600.0  # the task's own limit shows once running
            try:
                while not done.is_set():
                    now = time.perf_counter()
                    if not world.trial_active:
                        ready = world.state == "ready" and world.observed and world.connected
                        if started_at is None and ready and (
                            start_pressed_at is None or now - start_pressed_at > 2.0
                        ):
                            await send(Command(), start=True)  # the start button: pressed ...
                            start_pressed_at = now
                        else:
                            await send(Command())  # ... and released; an idle stick still sends
                    else:
                        if started_at is None:
                            started_at = now
                            limit = world.time_limit_s or limit
                        command = participant.command()
                        moving = command.axes != (0.0, 0.0)
                        if not moving:
                            probe["sent"] = None
                            if rest_since is None:
                                rest_since = now
                        elif rest_since is not None:
                            # A move from rest: time it to the first viewer frame showing motion.
                            if now - rest_since >= REST_BEFORE_PROBE_S:
                                probe["sent"] = time.perf_counter()
                                record.probes += 1
                            rest_since = None
                        elif probe["sent"] is not None and now - probe["sent"] > PROBE_TIMEOUT_S:
                            probe["sent"] = None
                        await send(command)
                    if started_at is not None and now - started_at > limit + 60.0:
                        raise RealtimePilotError(f"{self.code}: trial {step.key!r} did not end within its time limit")
                    if started_at is None and start_pressed_at is not None and now - start_pressed_at > 30.0:
                        raise RealtimePilotError(f"{self.code}: trial {step.key!r} did not start")
                    next_at += period
                    delay = next_at - time.perf_counter()
                    if delay > 0:
                        await asyncio.sleep(delay)
                        record.send_lag_s.append(max(0.0, time.perf_counter() - next_at))
                    else:
                        record.send_lag_s.append(-delay)
                        next_at = time.perf_counter()  # behind: send now and keep the cadence from here
                        await asyncio.sleep(0)
            except websockets.exceptions.ConnectionClosed as exc:
                await asyncio.sleep(0.1)  # the status receiver may still hand over the server's reason
                if not failure:
                    failure.append(f"the server closed the input connection ({exc})")
            finally:
                receiver.cancel()
                viewer.cancel()
                await asyncio.gather(receiver, viewer, return_exceptions=True)
        record.observations = world.observations
        record.subgoals_reached = participant.log.subgoals_reached
        record.mode_presses = participant.log.mode_presses
        record.resets = participant.log.resets
        if failure:
            raise RealtimePilotError(f"{self.code}: the server refused the trial: {failure[0]}")
        end = record.end or {}
        if end.get("error"):
            raise RealtimePilotError(f"{self.code}: the server could not save trial {step.key!r}")
        if not end.get("interrupted"):
            stored = await asyncio.to_thread(pilot.completed_trial, self.participant_id, step.key)
            self.block_trials[step.block_position].append(stored)
        if pilot.log is not None:
            outcome = end.get("interruption") if end.get("interrupted") else end.get("reason")
            pilot.log(
                f"{self.code} {step.key}: {outcome} (attempt {self.attempts[step.key]}; "
                f"{record.subgoals_reached} subgoals, {record.mode_presses} mode presses, {record.resets} resets)"
            )


class _RealtimePilot:
    def __init__(self, *, factory, server_url: str, checkpoint_dir: Path, skill: ParticipantSkill, log) -> None:
        self.factory = factory
        self.server_url = server_url.rstrip("/")
        self.checkpoint_dir = checkpoint_dir
        self.realtime_skill = dataclasses.replace(
            skill, reaction_delay_s=max(0.0, skill.reaction_delay_s - OBSERVATION_DELAY_S)
        )
        self.log = log
        self.records: list[TrialRecord] = []

    def completed_trial(self, participant_id: int, step_key: str) -> TrialSummary:
        """The stored outcome of a finished trial step, as the surveys are synthesized from it."""
        with self.factory() as db:
            trial = runs.completed_trial(db, participant_id, step_key)
            if trial is None:
                raise RealtimePilotError(f"trial step {step_key!r} ended but no completed trial is stored")
            return TrialSummary(trial.condition, bool(trial.success), float(trial.duration_s or 0.0), trial.time_limit_s)

    def view(self, participant_id: int):
        from server.storage.tables import Participant

        with self.factory() as db:
            participant = db.get(Participant, participant_id)
            view = participation.participant_view(db, participant)
            _ = participant.study.seed  # loaded while the session is open
            return view


def check_server(server_url: str, token: str, db_url: str) -> None:
    """Raise :class:`ConfigError` unless a teleop-study server at ``server_url`` answers for the
    participant link ``token`` (that is, serves the database the pilot writes to)."""
    import httpx

    try:
        response = httpx.get(f"{server_url}/p/{token}", timeout=10.0)
    except httpx.HTTPError as exc:
        raise ConfigError(
            f"no server answers at {server_url} ({exc}); start one on the same database first: "
            f"teleop-study serve --db {db_url}"
        ) from None
    if response.status_code == 404:
        raise ConfigError(
            f"the server at {server_url} does not know this pilot's participants: it serves another "
            f"database than {db_url}; start it with: teleop-study serve --db {db_url}"
        )
    if response.status_code != 200:
        raise ConfigError(f"the server at {server_url} answered {response.status_code} for a participant link")


def run_realtime_pilot(
    protocol_path: str | Path,
    *,
    participants: int,
    seed: int,
    db_url: str,
    server_url: str,
    checkpoint_dir: Path,
    skill: ParticipantSkill | None = None,
    study_name: str | None = None,
    log=None,
) -> RealtimeReport:
    """Create a study from ``protocol_path`` in ``db_url``, enrol ``participants`` simulated
    participants and run them all at once against the server at ``server_url`` (which must serve
    ``db_url``), in real time; returns what they did and the load figures."""
    import httpx

    from server.pilot.pilot import create_pilot_study
    from server.services import audit
    from server.storage import make_engine, make_session_factory, upgrade

    protocol, source = load_protocol(protocol_path, checkpoint_dir=checkpoint_dir)
    upgrade(db_url)
    engine = make_engine(db_url)
    factory = make_session_factory(engine)
    try:
        with factory() as db:
            study, enrolled = create_pilot_study(
                db, protocol, source, participants=participants, seed=seed, name=study_name,
                base_url=server_url, mode="realtime",
            )
            report = RealtimeReport(study_id=study.id, study_name=study.name)
        check_server(server_url, enrolled[0].token, db_url)
        with factory() as db:
            from server.services import enrolment

            ids = [enrolment.participant_by_token(db, e.token).id for e in enrolled]
        pilot = _RealtimePilot(
            factory=factory, server_url=server_url, checkpoint_dir=checkpoint_dir, skill=skill or ParticipantSkill(),
            log=log,
        )
        people = [
            _Participant(pilot, e.participant, e.token, pid, seed + i) for i, (e, pid) in enumerate(zip(enrolled, ids))
        ]

        async def run_all() -> float:
            started = time.perf_counter()
            async with httpx.AsyncClient(
                base_url=pilot.server_url, headers={"Origin": pilot.server_url}, timeout=30.0
            ) as http:
                await asyncio.gather(*(p.run(http) for p in people))
            return time.perf_counter() - started

        load_before = load_average()
        wall_s = asyncio.run(run_all())
        report.participants = [p.code for p in people]
        report.records = pilot.records
        with factory() as db:
            report.success_by_condition, report.load = _summarize(db, study.id, pilot.records)
            audit.record(db, actor="pilot", action="study.pilot", study_id=study.id, participants=participants,
                         realtime=True)
            db.commit()
        report.load.update({
            "participants": participants,
            "wall_s": round(wall_s, 1),
            "load_average_before": load_before,
            "load_average_after": load_average(),
        })
    finally:
        engine.dispose()
    return report


def _summarize(db, study_id: int, records: list[TrialRecord]) -> tuple[dict[str, float], dict[str, Any]]:
    """Success by condition and the load figures, from the server's stored trials."""
    from sqlalchemy import select

    from server.storage.tables import Participant, Trial

    trials = db.scalars(
        select(Trial).join(Participant, Trial.participant_id == Participant.id).where(Participant.study_id == study_id)
    ).all()
    successes: dict[str, list[bool]] = defaultdict(list)
    ticks = missed = skipped = 0
    rtf: list[float] = []
    server_ms: list[float] = []
    missed_at_start = missed_at_end = 0
    for trial in trials:
        if trial.status == "completed" and trial.phase == "test":
            successes[trial.condition].append(bool(trial.success))
        timing = trial.timing or {}
        ticks += int(timing.get("ticks", 0))
        missed += int(timing.get("missed_ticks", 0))
        skipped += int(timing.get("skipped_ticks", 0))
        if timing.get("real_time_factor") is not None:
            rtf.append(float(timing["real_time_factor"]))
        server_ms.extend(float(x) for x in timing.get("input_to_pose_ms", ()))
        times = [float(t) for t in timing.get("missed_at_s", ())]
        missed_at_start += sum(t < EDGE_S for t in times)
        if trial.duration_s is not None:
            missed_at_end += sum(t >= EDGE_S and t > trial.duration_s - EDGE_S for t in times)
    load = {
        "trials": len(trials),
        "trials_completed": sum(t.status == "completed" for t in trials),
        "trials_interrupted": sum(t.status == "interrupted" for t in trials),
        "trials_with_timing": sum(t.timing is not None for t in trials),
        "ticks": ticks,
        "missed_ticks": missed,
        "missed_fraction": round(missed / ticks, 5) if ticks else None,
        "skipped_ticks": skipped,
        "missed_in_first_second": missed_at_start,
        "missed_in_last_second": missed_at_end,
        "real_time_factor": {
            "min": round(min(rtf), 4), "median": round(float(np.median(rtf)), 4), "max": round(max(rtf), 4)
        } if rtf else None,
        "input_to_pose_server": percentiles([x / 1000.0 for x in server_ms]),
        "input_to_pose_client": percentiles([x for r in records for x in r.client_latencies_s]),
        "client_send_lag": percentiles([x for r in records for x in r.send_lag_s]),
        "latency_probes": sum(r.probes for r in records),
        "messages_sent": sum(r.messages_sent for r in records),
    }
    rates = {c: round(float(np.mean(v)), 4) for c, v in sorted(successes.items())}
    return rates, load
