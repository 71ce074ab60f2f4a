"""Shared fixtures: a fresh database per test, on SQLite (a file in tmp_path) or on the local
PostgreSQL server (a uniquely named database on 127.0.0.1:5432, user postgres, dropped afterwards).

When PostgreSQL is unreachable its tests are skipped, except under ``CI=true``, where they fail with
the reason: CI must exercise both databases.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings

# Under CI every property test draws the same examples on every run: a red build then always
# reproduces, and a green one cannot turn red by chance.
settings.register_profile("ci", derandomize=True, database=None)
if os.environ.get("CI") == "true":
    settings.load_profile("ci")

PG_HOST = os.environ.get("TELEOP_TEST_PG_HOST", "127.0.0.1")
PG_PORT = int(os.environ.get("TELEOP_TEST_PG_PORT", "5432"))
PG_USER = os.environ.get("TELEOP_TEST_PG_USER", "postgres")


def _pg_admin_connect():
    import psycopg

    return psycopg.connect(host=PG_HOST, port=PG_PORT, user=PG_USER, dbname="postgres", autocommit=True, connect_timeout=3)


def _postgres_unavailable(reason: str) -> None:
    message = (
        f"PostgreSQL at {PG_HOST}:{PG_PORT} (user {PG_USER}) is unreachable: {reason}. "
        "Start it (pg_ctlcluster <version> main start) or set TELEOP_TEST_PG_HOST/PORT/USER."
    )
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(message, pytrace=False)
    pytest.skip(message)


@pytest.fixture
def sqlite_url(tmp_path) -> str:
    """URL of a fresh, empty SQLite file for this test."""
    return f"sqlite:///{tmp_path / 'teleop-test.db'}"


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """URL of a fresh, empty PostgreSQL database for this test, dropped afterwards."""
    try:
        admin = _pg_admin_connect()
    except Exception as exc:  # noqa: BLE001 - any connection failure means "unreachable"
        _postgres_unavailable(str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__)
    name = f"teleop_test_{uuid.uuid4().hex[:16]}"
    with admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql://{PG_USER}@{PG_HOST}:{PG_PORT}/{name}"
    finally:
        with _pg_admin_connect() as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def db_url(request) -> str:
    """A fresh database of each kind in turn: the test runs once on SQLite and once on PostgreSQL."""
    fixture = "sqlite_url" if request.param == "sqlite" else "postgres_url"
    return request.getfixturevalue(fixture)


@pytest.fixture
def migrated_url(db_url: str) -> str:
    """``db_url`` migrated to the newest schema."""
    from server.storage import upgrade

    upgrade(db_url)
    return db_url


@pytest.fixture
def engine(migrated_url: str):
    from server.storage import make_engine

    engine = make_engine(migrated_url)
    yield engine
    engine.dispose()


@pytest.fixture
def db(engine):
    """A session on a freshly migrated database."""
    from server.storage import make_session_factory

    session = make_session_factory(engine)()
    yield session
    session.close()


@pytest.fixture
def sqlite_db(sqlite_url):
    """A session on a freshly migrated SQLite database only (for tests that need no PostgreSQL run)."""
    from server.storage import make_engine, make_session_factory, upgrade

    upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    session = make_session_factory(engine)()
    yield session
    session.close()
    engine.dispose()


# --- study helpers -------------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
DEMO_PROTOCOL = ROOT / "study_protocols" / "demo.yaml"

#: A protocol on engineered maps with two cohorts at one site and one at another, three conditions
#: (six Williams sequences) in the first block: small, but with every allocation feature.
COHORT_PROTOCOL = """
name: cohort_test
title: Cohort test
robot: panda
seed: 4242
consent: Consent text.
instructions: Instruction text.
practice: {task: practice_blocks, map: joint_ms, trials: 1, time_limit_s: 5}
blocks:
  - id: reach
    task: pick_place
    condition_order: williams
    conditions:
      - {map: cartesian_ms, name: xy, config: {mode_set: xy_zyaw_rollpitch}, n_modes: 3}
      - {map: cartesian_ms, name: six, config: {mode_set: six_axis}, n_modes: 6}
      - {map: joint_ms, n_modes: 4}
    test: {trials: 1, time_limit_s: 5}
    surveys: [competence]
cohorts:
  - {name: north_a, site: north, target_n: 4}
  - {name: north_b, site: north, target_n: 4}
  - name: south
    site: south
    blocks:
      - id: only
        task: table_cleaning
        conditions: [{map: cartesian_ms}, {map: joint_ms}]
        condition_order: williams
        test: {trials: 1, time_limit_s: 5}
"""


@pytest.fixture(scope="session")
def demo_study():
    """A function ``demo_study(db, **kwargs)`` that creates the demo study and returns it."""
    from server.protocols import load_protocol
    from server.services import studies

    def create(db, **kwargs):
        protocol, source = load_protocol(DEMO_PROTOCOL)
        return studies.create_study(db, protocol, source, actor="test", **kwargs)

    return create


@pytest.fixture(scope="session")
def cohort_study():
    """A function ``cohort_study(db)`` that creates :data:`COHORT_PROTOCOL` as a study."""
    from server.protocols import parse_protocol
    from server.services import studies

    def create(db, **kwargs):
        return studies.create_study(db, parse_protocol(COHORT_PROTOCOL), COHORT_PROTOCOL, actor="test", **kwargs)

    return create


def synthetic_ticks(n: int, *, n_joints: int = 7, modes: tuple[int, ...] = (0,), t0: float = 0.0, rate: float = 100.0):
    """A tick batch with the control loop's columns: ``n`` ticks at ``rate`` Hz, the mode cycling
    through ``modes`` in equal runs, smooth joystick and end-effector motion."""
    import numpy as np

    t = t0 + np.arange(n) / rate
    run = max(1, n // len(modes))
    mode = np.array([modes[min(i // run, len(modes) - 1)] for i in range(n)], dtype=np.int64)
    phase = 2 * np.pi * t / max(n / rate, 1e-9)
    columns = {
        "t": t,
        "axis_0": 0.8 * np.sin(phase),
        "axis_1": 0.5 * (1 - np.cos(phase)),
        "gripper_cmd": np.clip(t / t[-1] if t[-1] > 0 else t, 0, 1),
        "button_mode": np.zeros(n, dtype=np.int64),
        "button_reset": np.zeros(n, dtype=np.int64),
        "button_start": np.zeros(n, dtype=np.int64),
        "mode": mode,
    }
    for j in range(n_joints):
        columns[f"q_{j}"] = 0.1 * j + 0.2 * np.sin(phase + j)
        columns[f"qdot_{j}"] = 0.2 * np.cos(phase + j)
        columns[f"qdot_cmd_{j}"] = 0.2 * np.cos(phase + j)
    columns.update(
        ee_x=0.5 + 0.1 * np.sin(phase), ee_y=0.1 * (1 - np.cos(phase)), ee_z=0.3 + 0.0 * t,
        ee_qw=np.ones(n), ee_qx=np.zeros(n), ee_qy=np.zeros(n), ee_qz=np.zeros(n),
        gripper_pos=0.04 * np.ones(n),
    )
    return columns


@pytest.fixture(scope="session")
def run_participant():
    """A function ``run_participant(db, participant, ticks_per_trial=200)`` that takes a participant
    through every step: pages, trials (ticks, events, end) and surveys (all items answered)."""
    from server.protocols import get_instrument
    from server.services import runs
    from server.services.enrolment import plan_of
    from server.services.runs import EventRecord

    def run(db, participant, *, ticks_per_trial: int = 200, stop_after: int | None = None):
        plan = plan_of(participant)
        visit = runs.open_visit(db, participant)
        done = set(runs.progress(db, participant).done)
        for index, step in enumerate(plan.steps):
            if stop_after is not None and index >= stop_after:
                return
            if step.key in done:
                continue
            key = f"{participant.code}-{index:04d}"
            if step.kind in ("consent", "instructions"):
                runs.complete_step(db, participant, step.key, idempotency_key=key)
            elif step.kind == "trial":
                trial = runs.begin_trial(db, participant, step.key, idempotency_key=key, visit_id=visit.id)
                n_joints = 6 if step.robot == "gen3_lite" else 7
                modes = tuple(range(min(step.n_modes or 1, 3)))
                half = ticks_per_trial // 2
                runs.append_ticks(db, trial, 0, synthetic_ticks(half, n_joints=n_joints, modes=modes[:1] or (0,)))
                runs.append_ticks(
                    db, trial, 1,
                    synthetic_ticks(ticks_per_trial - half, n_joints=n_joints, modes=modes[1:] or modes, t0=half / 100.0),
                )
                runs.record_events(db, trial, [
                    EventRecord(0, 0.0, "trial_start"),
                    EventRecord(1, 0.5, "mode_switch", "1"),
                    EventRecord(2, 0.7, "reset_voluntary"),
                    EventRecord(3, 0.9, "reset_involuntary", "object_fell"),
                    EventRecord(4, 1.1, "subtask", "grasp"),
                ])
                runs.end_trial(
                    db, trial, end_reason="success", duration_s=ticks_per_trial / 100.0, outcome="complete",
                    events=[EventRecord(5, ticks_per_trial / 100.0, "trial_end", "success")],
                )
            else:
                instrument = get_instrument(step.instrument)
                answers = {
                    name: (index % 2 if name.startswith("pair:") else instrument.minimum + instrument.step * (i % 3))
                    for i, name in enumerate(instrument.item_names)
                }
                runs.submit_survey(db, participant, step.key, answers, idempotency_key=key)

    return run
