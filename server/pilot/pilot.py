"""Pilot a whole protocol with simulated participants, through the same study logic and storage as
real participants: allocation, consent, practice, trials, surveys and completion.

Each participant is enrolled (and marked simulated), opens a session, and works through the next
step of its plan until none is left, using the same service calls as the participant pages: page
steps complete, trial steps begin, run in the control loop driven by a
:class:`~server.control.simulated_participant.SimulatedParticipant`, and store their tick batches, events and
end through :func:`server.services.participation.store_result`; survey steps are answered by
:mod:`server.pilot.surveys`.
"""

from __future__ import annotations

import time
from collections import defaultdict, deque
from collections.abc import Generator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from server.control.loop import ControlLoop, LoopConfig
from server.live.loaded import build_action_map
from server.live.trial import TrialResult
from server.control.simulated_participant import ParticipantSkill, run_simulated_trial
from server.kernel.fanout import executor_or_local, width
from server.pilot.surveys import TrialSummary, answer_survey_step
from server.protocols import load_protocol
from server.services import audit, enrolment, participation, runs, studies
from server.sim.scene import Scene
from server.storage import make_engine, make_session_factory, upgrade


@dataclass
class PilotReport:
    """What a pilot run did."""

    study_id: int
    study_name: str
    participants: list[str] = field(default_factory=list)
    trials: int = 0
    successes_by_condition: dict[str, list[bool]] = field(default_factory=lambda: defaultdict(list))
    wall_s: float = 0.0
    simulated_s: float = 0.0

    def success_by_condition(self) -> dict[str, float]:
        """Success rate of the test trials per condition."""
        return {c: round(float(np.mean(v)), 4) for c, v in sorted(self.successes_by_condition.items())}


def run_pilot(
    protocol_path: str | Path,
    *,
    participants: int,
    seed: int,
    db_url: str,
    checkpoint_dir: Path,
    skill: ParticipantSkill | None = None,
    study_name: str | None = None,
    log=None,
    executor: Executor | None = None,
) -> PilotReport:
    """Create a study from ``protocol_path``, enrol ``participants`` simulated participants and run
    each through its whole plan, headless and faster than real time.

    Each trial's simulation is one unit of work on ``executor`` (e.g. a Ray cluster,
    :mod:`server.cluster`); default here, one participant after another. This process does every
    database step; up to :func:`~server.kernel.fanout.width` participants are under way at once,
    and the stored results do not depend on where the trials ran.
    """
    protocol, source = load_protocol(protocol_path, checkpoint_dir=checkpoint_dir)
    upgrade(db_url)
    engine = make_engine(db_url)
    factory = make_session_factory(engine)
    started = time.perf_counter()
    try:
        with factory() as db:
            study, enrolled = create_pilot_study(
                db, protocol, source, participants=participants, seed=seed, name=study_name,
                base_url="http://pilot.invalid", mode="headless",
            )
            report = PilotReport(study_id=study.id, study_name=study.name)
        flows = [_participant_flow(factory, entry.token, report, checkpoint_dir, seed + index, log)
                 for index, entry in enumerate(enrolled)]
        with executor_or_local(executor) as pool:
            _drive(flows, pool, skill)
        report.participants.extend(entry.participant for entry in enrolled)
        with factory() as db:
            audit.record(db, actor="pilot", action="study.pilot", study_id=report.study_id, participants=participants)
            db.commit()
    finally:
        engine.dispose()
    report.wall_s = time.perf_counter() - started
    return report


def create_pilot_study(db, protocol, source: str, *, participants: int, seed: int, name: str | None,
                       base_url: str, mode: str):
    """Create the pilot's study (named ``<protocol>-pilot-<seed>`` unless ``name`` is given, with
    ``-realtime`` for a realtime run) and enrol its simulated participants; returns the study and
    the enrolment entries (codes, tokens, links under ``base_url``)."""
    default = f"{protocol.name}-pilot-{seed}" + ("-realtime" if mode == "realtime" else "")
    study = studies.create_study(db, protocol, source, actor="pilot", seed=seed, name=name or default)
    enrolled = enrolment.enroll(db, study, participants, actor="pilot", base_url=base_url, simulated=True)
    return study, enrolled


def _drive(flows: list, executor: Executor, skill: ParticipantSkill | None) -> None:
    """Run the participants' flows: each yields the trial specs it needs simulated and is sent
    back their results. At most ``width(executor)`` flows wait for a trial at once, in order."""
    waiting = deque(flows)
    running: dict[Future, Generator] = {}

    def advance(flow: Generator, result) -> None:
        try:
            spec = flow.send(result)
        except StopIteration:
            return
        running[executor.submit(_simulate, spec, skill)] = flow

    while waiting or running:
        while waiting and len(running) < width(executor):
            advance(waiting.popleft(), None)
        if running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in sorted(done, key=list(running).index):
                advance(running.pop(future), future.result())


def _participant_flow(factory, token: str, report, checkpoint_dir, seed, log) -> Generator:
    """One participant's whole plan through the services, in this process: yields each trial's
    spec and is sent its ``(result, time limit)``."""
    with factory() as db:
        participant = enrolment.participant_by_token(db, token)
        yield from _run_participant(db, factory, participant, report, checkpoint_dir, seed, log)


def _run_participant(db, factory, participant, report, checkpoint_dir, seed, log) -> Generator:
    rng = np.random.default_rng([seed, 11])
    visit = runs.open_visit(db, participant)
    block_trials: dict[int, list[TrialSummary]] = defaultdict(list)
    while True:
        view = participation.participant_view(db, participant)
        step = view.step
        if step is None:
            break
        if step.kind in ("consent", "instructions"):
            runs.complete_step(db, participant, step.key, idempotency_key=participation.new_idempotency_key())
            continue
        if step.kind == "survey":
            answers = answer_survey_step(step, block_trials[step.block_position], rng)
            runs.submit_survey(db, participant, step.key, answers, idempotency_key=participation.new_idempotency_key())
            continue
        attempt = runs.next_attempt(db, participant, step.key)
        spec = participation.trial_spec(view, attempt=attempt, checkpoint_dir=checkpoint_dir)
        trial = runs.begin_trial(
            db, participant, step.key, idempotency_key=participation.new_idempotency_key(), visit_id=visit.id
        )
        db.commit()  # nothing of this participant's stays open while its trial runs elsewhere
        result, time_limit_s = yield spec
        participation.store_result(factory, trial.id, result)
        db.expire_all()
        report.trials += 1
        report.simulated_s += result.duration_s
        block_trials[step.block_position].append(
            TrialSummary(step.condition, result.success, result.duration_s, time_limit_s)
        )
        if step.phase == "test":
            report.successes_by_condition[step.condition or step.map or ""].append(result.success)
        if log is not None:
            log(f"{participant.code} {step.key}: {result.end_reason} after {result.duration_s:.1f} s")
    runs.close_visit(db, visit.id, reason="completed")


def _simulate(spec, skill: ParticipantSkill | None):
    """Run one trial spec with a simulated participant (seeded by the spec's seed, as the scene
    is); returns a live-session style result and the time limit that applied, in [s]."""
    scene = Scene(spec.task, spec.robot)
    action_map = build_action_map(spec, scene.robot_name)
    loop = ControlLoop(scene, action_map, config=LoopConfig(time_limit_s=spec.time_limit_s), seed=spec.seed)
    started = time.time()
    run_simulated_trial(loop, seed=spec.seed, skill=skill)
    result = TrialResult.from_loop(
        spec, loop, interruption=None, mode_labels=action_map.mode_labels(), started_at=started, ticks=loop.ticks()
    )
    return result, loop.time_limit_s
