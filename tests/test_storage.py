"""Storage: migrations against the models, engine settings, the audit log, allocation (also under
concurrency), idempotency, resume after a crash, and durability under kill -9."""

from __future__ import annotations

import collections
import io
import json
import os
import signal
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import func, select, text
from sqlalchemy.exc import DBAPIError

from server.kernel.errors import ConfigError
from server.protocols import build_plan, from_snapshot
from server.services import enrolment, runs, studies
from server.services.errors import ConflictError, EnrolmentClosedError, StepOrderError
from server.services.runs import EventRecord
from server.storage import head_revision, make_engine, make_session_factory, normalize_url, upgrade
from server.storage.tables import (
    AuditEntry,
    Base,
    Event,
    Participant,
    StepCompletion,
    SurveyResponse,
    SurveySubmission,
    TickBatch,
    Trial,
    Visit,
)
from server.storage.ticks import TickBatchError, decode_batch, encode_batch

ROOT = Path(__file__).resolve().parents[1]


# --- schema -------------------------------------------------------------------------------------


def test_migrations_match_the_models(engine):
    with engine.connect() as connection:
        diffs = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    assert diffs == []


def test_upgrade_is_idempotent(migrated_url):
    assert upgrade(migrated_url) == head_revision() == "0006"


def test_sqlite_pragmas(sqlite_url):
    engine = make_engine(sqlite_url, busy_timeout_ms=1234)
    with engine.connect() as connection:
        pragma = lambda name: connection.exec_driver_sql(f"PRAGMA {name}").scalar()  # noqa: E731
        assert pragma("journal_mode") == "wal"
        assert pragma("synchronous") == 2  # FULL
        assert pragma("foreign_keys") == 1
        assert pragma("busy_timeout") == 1234
    engine.dispose()


def test_sqlite_writers_serialise_but_snapshots_do_not_block(sqlite_url):
    from sqlalchemy.exc import OperationalError

    from server.storage.engine import begin_read_snapshot

    upgrade(sqlite_url)
    holder, writer = make_engine(sqlite_url), make_engine(sqlite_url, busy_timeout_ms=100)
    insert = text("INSERT INTO users (username, password_hash, role, is_active, created_at) "
                  "VALUES (:u, 'x', 'analyst', 1, '2024-01-01')")
    with make_session_factory(holder)() as first:
        first.execute(select(func.count(Participant.id)))  # BEGIN IMMEDIATE: holds the write lock
        with writer.connect() as connection, pytest.raises(OperationalError, match="database is locked"):
            connection.execute(insert, {"u": "blocked"})
        first.rollback()
        begin_read_snapshot(first)  # BEGIN DEFERRED: a reader only
        first.execute(select(func.count(Participant.id)))
        with writer.begin() as connection:
            connection.execute(insert, {"u": "writes_during_export"})
    holder.dispose()
    writer.dispose()


def test_urls_are_normalised():
    assert normalize_url("postgresql://u@h:5432/d").drivername == "postgresql+psycopg"
    assert normalize_url("postgres://u@h/d").drivername == "postgresql+psycopg"
    assert normalize_url("sqlite:///x.db").drivername == "sqlite"
    with pytest.raises(ConfigError, match="unsupported database 'mysql'"):
        normalize_url("mysql://u@h/d")
    with pytest.raises(ConfigError, match="cannot parse database URL"):
        normalize_url("not a url")


def test_foreign_keys_are_enforced(db):
    db.add(StepCompletion(participant_id=999, step_key="consent", idempotency_key="page:dangling1"))
    with pytest.raises(DBAPIError):
        db.commit()
    db.rollback()


def test_audit_log_is_append_only(db, demo_study):
    study = demo_study(db)
    entry = db.scalar(select(AuditEntry).where(AuditEntry.study_id == study.id))
    assert entry.action == "study.create" and entry.detail["seed"] == study.seed
    for statement in ("UPDATE audit_log SET actor = 'someone else'", "DELETE FROM audit_log"):
        with pytest.raises(DBAPIError, match="append-only"):
            db.execute(text(statement))
        db.rollback()
    assert db.scalar(select(func.count(AuditEntry.id))) == 1


# --- tick batches -------------------------------------------------------------------------------


def test_tick_batches_round_trip():
    columns = {"t": np.arange(5) / 100.0, "mode": np.array([0, 0, 1, 1, 2]), "q_0": np.linspace(0, 1, 5)}
    blob, names, n = encode_batch(columns)
    assert names == ["t", "mode", "q_0"] and n == 5
    decoded = decode_batch(blob)
    assert decoded["mode"].dtype.kind == "i"
    for name, values in columns.items():
        np.testing.assert_array_equal(decoded[name], values)


def test_tick_batches_are_stored_as_one_record_array_and_earlier_archives_still_read_back():
    columns = {"t": np.arange(50) / 100.0, "mode": np.zeros(50, dtype=np.int8), "q_0": np.sin(np.arange(50))}
    blob, _, _ = encode_batch(columns)
    records = np.load(io.BytesIO(blob), allow_pickle=False)  # one .npy, not a zip of one per column
    assert isinstance(records, np.ndarray) and records.dtype.names == ("t", "mode", "q_0")
    assert records.dtype["mode"] == np.int8 and records.shape == (50,)
    earlier = []
    for save in (np.savez, np.savez_compressed):  # what batches stored before looked like
        archive = io.BytesIO()
        save(archive, **columns)
        earlier.append(archive.getvalue())
    with zipfile.ZipFile(io.BytesIO(earlier[0])) as archive:
        assert len(archive.infolist()) == len(columns)
    for stored in (blob, *earlier):
        decoded = decode_batch(stored)
        assert list(decoded) == list(columns)
        for name, values in columns.items():
            np.testing.assert_array_equal(decoded[name], values)
            assert decoded[name].dtype == values.dtype and decoded[name].flags.c_contiguous


def test_a_stored_blob_that_is_not_a_record_array_is_refused():
    plain = io.BytesIO()
    np.save(plain, np.zeros(4))
    with pytest.raises(TickBatchError, match="1-D record array"):
        decode_batch(plain.getvalue())


@pytest.mark.parametrize(
    ("columns", "message"),
    [
        ({}, "needs at least one column"),
        ({"q_0": np.zeros(3)}, "needs a 't' column"),
        ({"t": np.zeros(3), "q_0": np.zeros(4)}, "equal lengths"),
        ({"t": np.zeros((3, 2))}, "must be 1-D"),
        ({"t": np.array(["a", "b"])}, "must be numeric"),
        ({"t": np.array([0.0, np.nan])}, "must be finite"),
    ],
)
def test_bad_tick_batches_are_refused(columns, message):
    with pytest.raises(TickBatchError, match=message):
        encode_batch(columns)


# --- enrolment and allocation -------------------------------------------------------------------


def test_enrolment_balances_sequences_and_is_reproducible(db, cohort_study):
    study = cohort_study(db)
    created = enrolment.enroll(db, study, 14, actor="test", base_url="http://x", site="north")
    assert [e.participant for e in created] == [f"P{i:04d}" for i in range(1, 15)]
    assert all(e.link == f"http://x/p/{e.token}" and len(e.token) >= 32 for e in created)
    by_cohort = collections.defaultdict(list)
    for e in created:
        by_cohort[e.cohort].append(e)
    assert sorted(by_cohort) == ["north_a", "north_b"] and [len(v) for v in by_cohort.values()] == [7, 7]
    for members in by_cohort.values():
        assert [e.slot for e in members] == list(range(7))
        counts = collections.Counter(e.sequence for e in members)
        assert len(counts) == 6 and max(counts.values()) - min(counts.values()) <= 1
    # Every stored plan is recomputed exactly from the study seed and the recorded slot.
    for participant in db.scalars(select(Participant)):
        protocol = from_snapshot(participant.protocol_version.protocol)
        assert participant.plan == build_plan(protocol, participant.cohort, participant.slot, study.seed).model_dump(mode="json")
    # Tokens are stored only as hashes.
    stored = {p.token_hash for p in db.scalars(select(Participant))}
    assert not any(e.token in stored for e in created)


def test_cohorts_fill_by_completed_participants(db, cohort_study, run_participant):
    study = cohort_study(db)
    first = enrolment.enroll(db, study, 2, actor="test", base_url="http://x", site="north")
    assert [e.cohort for e in first] == ["north_a", "north_b"]
    run_participant(db, enrolment.participant_by_token(db, first[0].token), ticks_per_trial=20)
    assert enrolment.participant_by_token(db, first[0].token).status == "completed"
    # north_a has one completed, north_b none: north_b takes new participants until it has as many
    # completed, however many it has allocated.
    nxt = enrolment.enroll(db, study, 3, actor="test", base_url="http://x", site="north")
    assert [e.cohort for e in nxt] == ["north_b", "north_b", "north_b"]
    run_participant(db, enrolment.participant_by_token(db, first[1].token), ticks_per_trial=20)
    # One completed each: ties go to the cohort with fewer allocated (north_a: 1, north_b: 4).
    assert [e.cohort for e in enrolment.enroll(db, study, 4, actor="test", base_url="http://x", site="north")] == [
        "north_a", "north_a", "north_a", "north_a"
    ]
    assert [e.cohort for e in enrolment.enroll(db, study, 1, actor="test", base_url="http://x", site="south")] == ["south"]


def test_enrolment_respects_pause_and_close(db, demo_study):
    study = demo_study(db)
    studies.set_enrolment(db, study, "paused", actor="test")
    with pytest.raises(EnrolmentClosedError, match="enrolment of study 'demo' is paused"):
        enrolment.enroll(db, study, 1, actor="test", base_url="http://x")
    studies.set_enrolment(db, study, "open", actor="test")
    assert len(enrolment.enroll(db, study, 1, actor="test", base_url="http://x")) == 1
    studies.set_enrolment(db, study, "closed", actor="test")
    with pytest.raises(ConflictError, match="it cannot become open"):
        studies.set_enrolment(db, study, "open", actor="test")
    actions = [e.action for e in db.scalars(select(AuditEntry).order_by(AuditEntry.id))]
    assert actions == ["study.create", "study.enrolment", "study.enrolment", "study.enroll", "study.enrolment"]


ENROL_LOOP = textwrap.dedent(
    """
    import json, sys
    from server.services import enrolment, studies
    from server.storage import make_engine, make_session_factory
    url, name, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
    engine = make_engine(url)
    db = make_session_factory(engine)()
    study = studies.get_study(db, name)
    out = []
    for _ in range(rounds):
        for e in enrolment.enroll(db, study, 1, actor="proc", base_url="http://x", site="north"):
            out.append([e.participant, e.cohort, e.slot, e.sequence])
    print(json.dumps(out))
    """
)


def _concurrent_enrolment(url: str, study_name: str, *, commands: bool = True) -> list[list]:
    """Two loops of single enrolments and (optionally) two `teleop-study enroll` commands, all at once."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    loops = [
        subprocess.Popen([sys.executable, "-c", ENROL_LOOP, url, study_name, "12"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
        for _ in range(2)
    ]
    clis = [
        subprocess.Popen([sys.executable, "-m", "server.cli", "enroll", study_name, "--n", "4", "--db", url, "--site",
                          "north", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
        for _ in range(2 if commands else 0)
    ]
    rows = []
    for proc in loops:
        out, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err
        rows += json.loads(out)
    for proc in clis:
        out, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err
        for item in json.loads(out):
            assert set(item) == {"participant", "link", "cohort", "sequence"}
            rows.append([item["participant"], item["cohort"], None, item["sequence"]])
    return rows


@pytest.mark.postgres
def test_concurrent_enrolment_on_postgresql(postgres_url, cohort_study):
    upgrade(postgres_url)
    engine = make_engine(postgres_url)
    db = make_session_factory(engine)()
    cohort_study(db)
    rows = _concurrent_enrolment(postgres_url, "cohort_test")
    assert len(rows) == 32
    assert len({r[0] for r in rows}) == 32  # no participant code handed out twice
    stored = list(db.scalars(select(Participant)))
    assert len(stored) == 32
    for cohort in ("north_a", "north_b"):
        members = [p for p in stored if p.cohort == cohort]
        assert sorted(p.slot for p in members) == list(range(len(members)))  # no slot twice, none skipped
        counts = collections.Counter(p.sequence for p in members)
        assert max(counts.values()) - min(counts.values(), default=0) <= 1
        assert len(counts) == min(6, len(members))
    sizes = collections.Counter(p.cohort for p in stored)
    assert abs(sizes["north_a"] - sizes["north_b"]) <= 1
    db.close()
    engine.dispose()


def test_concurrent_enrolment_on_sqlite(sqlite_url, cohort_study):
    upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    db = make_session_factory(engine)()
    cohort_study(db)
    rows = _concurrent_enrolment(sqlite_url, "cohort_test", commands=False)
    assert len({r[0] for r in rows}) == 24
    stored = list(db.scalars(select(Participant)))
    for cohort in ("north_a", "north_b"):
        members = [p for p in stored if p.cohort == cohort]
        assert sorted(p.slot for p in members) == list(range(len(members)))
        counts = collections.Counter(p.sequence for p in members)
        assert max(counts.values()) - min(counts.values()) <= 1
    db.close()
    engine.dispose()


# --- runs: order, idempotency, resume -----------------------------------------------------------


def _one(db, demo_study):
    study = demo_study(db)
    (e,) = enrolment.enroll(db, study, 1, actor="test", base_url="http://x")
    return enrolment.participant_by_token(db, e.token)


def test_steps_run_in_order_and_once(db, demo_study):
    participant = _one(db, demo_study)
    with pytest.raises(StepOrderError, match="step 'instructions' is not next; the next step is 'consent'"):
        runs.complete_step(db, participant, "instructions", idempotency_key="k-instructions")
    first = runs.complete_step(db, participant, "consent", idempotency_key="k-consent-1")
    again = runs.complete_step(db, participant, "consent", idempotency_key="k-consent-1")
    assert first.id == again.id  # a retry leaves one row
    with pytest.raises(StepOrderError, match="step 'consent' is already finished"):
        runs.complete_step(db, participant, "consent", idempotency_key="k-consent-2")
    assert participant.status == "active"
    runs.complete_step(db, participant, "instructions", idempotency_key="k-instructions")
    with pytest.raises(StepOrderError, match="step 'practice.1' is a trial; it finishes by its own request"):
        runs.complete_step(db, participant, "practice.1", idempotency_key="k-practice")


def test_trial_submissions_are_idempotent(db, demo_study):
    participant = _one(db, demo_study)
    runs.complete_step(db, participant, "consent", idempotency_key="k-consent")
    runs.complete_step(db, participant, "instructions", idempotency_key="k-instructions")
    trial = runs.begin_trial(db, participant, "practice.1", idempotency_key="k-trial-1")
    assert runs.begin_trial(db, participant, "practice.1", idempotency_key="k-trial-1").id == trial.id
    events = [EventRecord(0, 0.0, "trial_start"), EventRecord(1, 0.3, "mode_switch", "1")]
    assert runs.record_events(db, trial, events) == 2
    assert runs.record_events(db, trial, events + [EventRecord(2, 0.4, "subtask", "grasp")]) == 1
    assert runs.append_ticks(db, trial, 0, {"t": np.arange(3) / 100.0, "mode": np.zeros(3, dtype=int)}) is True
    assert runs.append_ticks(db, trial, 0, {"t": np.arange(3) / 100.0, "mode": np.zeros(3, dtype=int)}) is False
    ended = runs.end_trial(db, trial, end_reason="timeout", duration_s=5.0, outcome="failed")
    assert runs.end_trial(db, trial, end_reason="timeout", duration_s=5.0, outcome="failed").id == ended.id
    assert (ended.success, ended.status) == (False, "completed")
    assert db.scalar(select(func.count(Event.id))) == 3
    assert db.scalar(select(func.count(TickBatch.id))) == 1
    assert db.scalar(select(func.count(Trial.id))) == 1
    with pytest.raises(StepOrderError, match="step 'practice.1' is already finished"):
        runs.begin_trial(db, participant, "practice.1", idempotency_key="k-trial-redo")


def test_survey_submissions_are_idempotent_and_complete(db, demo_study, run_participant):
    participant = _one(db, demo_study)
    run_participant(db, participant, ticks_per_trial=10, stop_after=4)  # consent .. first test trial
    step = runs.progress(db, participant).next_step
    assert step.kind == "survey" and step.instrument == "competence"
    with pytest.raises(Exception, match=r"missing answer\(s\) for \['user_autonomy'\]"):
        runs.submit_survey(db, participant, step.key, {"user_confidence": 3, "task_completion": 4, "robot_navigation": 5},
                           idempotency_key="k-survey-bad")
    answers = {"user_confidence": 3, "task_completion": 4, "robot_navigation": 5, "user_autonomy": 6}
    submission, duplicate = runs.submit_survey(db, participant, step.key, answers, idempotency_key="k-survey-1")
    again, duplicate_again = runs.submit_survey(db, participant, step.key, answers, idempotency_key="k-survey-1")
    assert (duplicate, duplicate_again, again.id) == (False, True, submission.id)
    assert db.scalar(select(func.count(SurveySubmission.id))) == 1
    assert sorted(db.scalars(select(SurveyResponse.item))) == sorted(answers)
    with pytest.raises(ConflictError, match="idempotency key already used for another request"):
        runs.submit_survey(db, participant, runs.progress(db, participant).next_step.key, answers, idempotency_key="k-survey-1")


def test_interrupted_trial_is_kept_flagged_and_repeated(db, demo_study):
    participant = _one(db, demo_study)
    runs.complete_step(db, participant, "consent", idempotency_key="k-consent")
    runs.complete_step(db, participant, "instructions", idempotency_key="k-instructions")
    first_visit = runs.open_visit(db, participant)
    crashed = runs.begin_trial(db, participant, "practice.1", idempotency_key="k-attempt-1", visit_id=first_visit.id)
    runs.record_events(db, crashed, [EventRecord(0, 0.0, "trial_start")])
    # The browser reconnects: a new session flags the running trial and the step comes up again.
    runs.open_visit(db, participant)
    db.refresh(crashed)
    assert (crashed.status, crashed.end_reason, crashed.duration_s) == ("interrupted", "reconnected", 0.0)
    state = runs.progress(db, participant)
    assert state.next_step.key == "practice.1" and state.running_trial is None
    with pytest.raises(ConflictError, match="events go to running trials"):
        runs.record_events(db, crashed, [EventRecord(1, 0.1, "subtask", "grasp")])
    retry = runs.begin_trial(db, participant, "practice.1", idempotency_key="k-attempt-2")
    assert (retry.attempt, retry.status) == (2, "running")
    runs.end_trial(db, retry, end_reason="success", duration_s=3.0, outcome="complete")
    with pytest.raises(StepOrderError, match="was interrupted; start the step again"):
        runs.end_trial(db, crashed, end_reason="success", duration_s=1.0, outcome="complete")
    assert runs.progress(db, participant).next_step.key == "b1.c1.test.1"


def test_a_start_beside_running_sessions_flags_only_the_abandoned_attempts(db, demo_study):
    """With sessions that outlive a web server (Ray actors), a server's start spares the attempts
    whose session still runs; a lost session's attempt is flagged with its last stored tick."""
    study = demo_study(db)
    people = [enrolment.participant_by_token(db, e.token)
              for e in enrolment.enroll(db, study, 3, actor="test", base_url="http://x")]
    trials = []
    for i, participant in enumerate(people):
        runs.complete_step(db, participant, "consent", idempotency_key=f"k-consent-{i}")
        runs.complete_step(db, participant, "instructions", idempotency_key=f"k-instructions-{i}")
        visit = runs.open_visit(db, participant)
        trials.append(runs.begin_trial(db, participant, "practice.1", idempotency_key=f"k-trial-{i}", visit_id=visit.id))
    runs.append_ticks(db, trials[2], 0, {"t": np.array([0.01, 0.02, 1.5])})
    assert runs.running_trial(db, people[0].id).id == trials[0].id
    running = {people[0].id}
    flagged = runs.interrupt_abandoned(db, still_running=lambda pid: pid in running)
    assert sorted(t.id for t in flagged) == [trials[1].id, trials[2].id]
    db.expire_all()
    assert [(t.status, t.end_reason) for t in trials] == [
        ("running", None), ("interrupted", "server_stop"), ("interrupted", "server_stop")]
    open_visits = db.scalars(select(Visit.participant_id).where(Visit.ended_at.is_(None))).all()
    assert open_visits == [people[0].id]
    # The running session's node is lost later: flagged with the trial time of its last stored tick.
    runs.append_ticks(db, trials[0], 0, {"t": np.array([0.01, 0.02, 2.25])})
    runs.interrupt_lost(db, trials[0].id)
    db.expire_all()
    assert (trials[0].status, trials[0].end_reason, trials[0].duration_s) == ("interrupted", "node_lost", 2.25)
    assert runs.running_trial(db, people[0].id) is None
    assert runs.interrupt_lost(db, trials[0].id).end_reason == "node_lost"  # a no-op the second time


def test_withdrawn_participant_is_refused(db, demo_study):
    participant = _one(db, demo_study)
    enrolment.withdraw(db, participant, actor="test")
    with pytest.raises(ConflictError, match="has withdrawn"):
        runs.complete_step(db, participant, "consent", idempotency_key="k-consent")


# --- durability -----------------------------------------------------------------------------------

WORKER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from server.protocols import get_instrument
    from server.services import enrolment, runs
    from server.services.enrolment import plan_of
    from server.services.runs import EventRecord
    from server.storage import make_engine, make_session_factory
    db = make_session_factory(make_engine(sys.argv[1]))()
    for token in sys.argv[2:]:
        p = enrolment.participant_by_token(db, token)
        for i, step in enumerate(plan_of(p).steps):
            key = f"{p.code}-{i:03d}"
            if step.kind == "trial":
                trial = runs.begin_trial(db, p, step.key, idempotency_key=key)
                print("trial", trial.id, flush=True)
                for seq in range(40):
                    runs.record_events(db, trial, [EventRecord(seq, seq * 0.01, "mode_switch", str(seq % 3))])
                    print("event", trial.id, seq, flush=True)
                runs.append_ticks(db, trial, 0, {"t": np.arange(50) / 100.0})
                print("ticks", trial.id, flush=True)
                runs.end_trial(db, trial, end_reason="success", duration_s=0.5, outcome="complete")
                print("ended", trial.id, flush=True)
            elif step.kind == "survey":
                inst = get_instrument(step.instrument)
                sub, _ = runs.submit_survey(db, p, step.key, {n: inst.minimum for n in inst.item_names}, idempotency_key=key)
                print("survey", sub.id, flush=True)
            else:
                runs.complete_step(db, p, step.key, idempotency_key=key)
                print("step", p.id, step.key, flush=True)
    print("done", flush=True)
    """
)


def test_kill_minus_nine_loses_nothing_acknowledged(sqlite_url, demo_study):
    upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    db = make_session_factory(engine)()
    study = demo_study(db)
    tokens = [e.token for e in enrolment.enroll(db, study, 3, actor="test", base_url="http://x")]
    db.close()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", WORKER, sqlite_url, *tokens], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
    acks = []
    for line in proc.stdout:
        acks.append(line.split())
        # Kill mid-way through the second participant's trials.
        if sum(a[0] == "ended" for a in acks) >= 4 and acks[-1][0] == "event" and int(acks[-1][2]) >= 17:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert acks[-1][0] != "done"

    check = make_engine(sqlite_url)
    with make_session_factory(check)() as fresh:
        events = {(e.trial_id, e.seq) for e in fresh.scalars(select(Event))}
        trials = {t.id: t for t in fresh.scalars(select(Trial))}
        surveys = set(fresh.scalars(select(SurveySubmission.id)))
        batches = {b.trial_id for b in fresh.scalars(select(TickBatch))}
        steps = {(c.participant_id, c.step_key) for c in fresh.scalars(select(StepCompletion))}
        for ack in acks:
            kind = ack[0]
            if kind == "event":
                assert (int(ack[1]), int(ack[2])) in events
            elif kind == "trial":
                assert int(ack[1]) in trials
            elif kind == "ended":
                assert trials[int(ack[1])].status == "completed"
            elif kind == "ticks":
                assert int(ack[1]) in batches
            elif kind == "survey":
                assert int(ack[1]) in surveys
            elif kind == "step":
                assert (int(ack[1]), ack[2]) in steps
        assert sum(a[0] == "event" for a in acks) > 100
    check.dispose()
    engine.dispose()
