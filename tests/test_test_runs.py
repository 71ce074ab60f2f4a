"""Experimenters' test runs: they take no allocation slot and no participant code, and exports leave
them out unless asked; the schema's migration keeps existing participants."""

from __future__ import annotations

import csv
import json

from sqlalchemy import select, text

from server.services import enrolment, studies
from server.services.export import export_study
from server.storage import make_engine, make_session_factory, upgrade
from server.storage.tables import Participant


def _sequences(db, study, n: int) -> list[tuple[str, str, int]]:
    return [(e.participant, e.cohort, e.sequence) for e in enrolment.enroll(db, study, n, actor="t", base_url="http://x")]


def test_a_test_run_follows_the_next_plan_and_changes_no_allocation(db, cohort_study):
    study = cohort_study(db)
    first = _sequences(db, study, 3)
    run = enrolment.enroll_test_run(db, study, actor="user:erin", base_url="http://x")
    after = _sequences(db, study, 5)
    assert run.participant == "T001" and run.link.startswith("http://x/p/")
    # The test run previewed participant 4's plan; participant 4 still gets it.
    assert (run.cohort, run.sequence) == after[0][1:]
    assert enrolment.enroll_test_run(db, study, actor="user:erin", base_url="http://x").participant == "T002"

    # The same allocation without any test run (a twin study: same protocol, same seed).
    alone = cohort_study(db, name="cohort_alone", seed=study.seed)
    assert _sequences(db, alone, 8) == first + after
    assert studies.participant_count(db, study) == 8


def test_exports_leave_test_runs_out_unless_asked(db, demo_study, run_participant, tmp_path):
    study = demo_study(db)
    (person,) = enrolment.enroll(db, study, 1, actor="t", base_url="http://x")
    run = enrolment.enroll_test_run(db, study, actor="t", base_url="http://x")
    for link in (person, run):
        run_participant(db, enrolment.participant_by_token(db, link.token))

    default = export_study(db, study, tmp_path / "default", actor="t")
    with (tmp_path / "default" / "trials.csv").open() as handle:
        assert {row["participant"] for row in csv.DictReader(handle)} == {"P0001"}
    assert (default.participants, default.test_runs_excluded) == (1, 1)
    manifest = json.loads((tmp_path / "default" / "manifest.json").read_text())
    assert (manifest["test_runs"], manifest["test_runs_excluded"]) == ([], 1)

    export_study(db, study, tmp_path / "all", actor="t", include_test_runs=True)
    with (tmp_path / "all" / "trials.csv").open() as handle:
        assert {row["participant"] for row in csv.DictReader(handle)} == {"P0001", "T001"}
    assert json.loads((tmp_path / "all" / "manifest.json").read_text())["test_runs"] == ["T001"]


def test_the_migration_adds_the_flag_and_keeps_every_participant(sqlite_url, demo_study):
    engine = make_engine(sqlite_url)
    assert upgrade(engine=engine, revision="0003") == "0003"
    with make_session_factory(engine)() as db:
        study = demo_study(db)  # studies and protocol versions are the same at 0003
        version_id = studies.latest_version(db, study).id
        for code in ("P0001", "P0002"):
            db.execute(text(
                "INSERT INTO participants (study_id, protocol_version_id, code, token_hash, cohort, slot, sequence,"
                " plan, status, simulated, created_at) VALUES (:study, :version, :code, :code, 'main', :slot, 0,"
                " '{}', 'enrolled', 0, '2026-12-16 10:00:00')"
            ), {"study": study.id, "version": version_id, "code": code, "slot": int(code[-1])})
        db.commit()
    assert upgrade(engine=engine, revision="0004") == "0004"
    with make_session_factory(engine)() as db:
        rows = db.execute(select(Participant.code, Participant.test_run).order_by(Participant.code)).all()
    assert [tuple(r) for r in rows] == [("P0001", False), ("P0002", False)]
    engine.dispose()
