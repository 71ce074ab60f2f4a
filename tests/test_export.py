"""The de-identified export: files, columns, values computed from tick logs, de-identification,
audit, and the command-line path from an empty database to an export directory."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from sqlalchemy import select

from server.services import enrolment, runs
from server.services.export import SURVEY_COLUMNS, TRIAL_COLUMNS, export_study
from server.storage.migrate import head_revision
from server.storage.tables import AuditEntry

ROOT = Path(__file__).resolve().parents[1]


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def exported(demo_study, run_participant, tmp_path_factory):
    """The demo study with three participants who finished, one withdrawn, one who crashed mid-trial."""
    from server.storage import make_engine, make_session_factory, upgrade

    tmp_path = tmp_path_factory.mktemp("export")
    url = f"sqlite:///{tmp_path / 'export.db'}"
    upgrade(url)
    engine = make_engine(url)
    db = make_session_factory(engine)()
    study = demo_study(db)
    created = enrolment.enroll(db, study, 5, actor="test", base_url="http://x")
    people = [enrolment.participant_by_token(db, e.token) for e in created]
    for participant in people[:4]:
        run_participant(db, participant)
    enrolment.store_identity(db, people[0], kind="email", value="someone@example.org")
    enrolment.withdraw(db, people[3], actor="test")
    run_participant(db, people[4], stop_after=2)
    crashed = runs.begin_trial(db, people[4], "practice.1", idempotency_key="crashed-attempt")
    runs.open_visit(db, people[4])  # reconnect: the attempt is flagged interrupted
    summary = export_study(db, study, tmp_path / "out", actor="tester")
    yield {"db": db, "study": study, "created": created, "summary": summary, "out": tmp_path / "out", "crashed": crashed}
    db.close()
    engine.dispose()


def test_export_writes_every_file(exported):
    out = exported["out"]
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([
        "README", "analysis.json", "conditions.csv", "events.csv", "instruments.json", "interrupted_trials.csv",
        "manifest.json", "protocol_v1.yaml", "surveys.csv", "ticks.parquet", "trials.csv",
    ])
    manifest = json.loads((out / "manifest.json").read_text())
    assert (manifest["participants"], manifest["withdrawn_excluded"], manifest["trials"]) == (4, 1, 12)
    assert manifest["survey_items"] == 3 * 3 * (4 + 6)
    assert manifest["ticks"] == 12 * 200
    assert set(manifest["files"]) == set(names) - {"manifest.json"}


def test_trials_csv_columns_and_values(exported):
    rows = read_csv(exported["out"] / "trials.csv")
    header = list(rows[0])
    # The columns in its order, the four smoothness measures, then modes beyond three
    # (joint_ms on the 7-joint Panda has four), then whether the participant was simulated.
    assert header == [*TRIAL_COLUMNS, "mode_4_time_s", "simulated"]
    assert {row["simulated"] for row in rows} == {"False"}
    assert header[:18] == [
        "study", "participant", "cohort", "task", "condition", "trial", "practice", "success", "outcome", "duration_s",
        "resets_voluntary", "resets_involuntary", "mode_switches", "mode_1_time_s", "mode_2_time_s", "mode_3_time_s",
        "joystick_smoothness", "robot_smoothness",
    ]
    assert header[18:22] == ["joystick_sparc", "joystick_ldlj", "robot_sparc", "robot_ldlj"]
    assert len(rows) == 12
    assert {r["participant"] for r in rows} == {"P0001", "P0002", "P0003"}
    first = [r for r in rows if r["participant"] == "P0001"]
    assert [(r["task"], r["condition"], r["trial"], r["practice"]) for r in first][0] == ("practice_blocks", "cartesian_ms", "1", "True")
    assert {r["condition"] for r in first[1:]} == {"cartesian_ms", "joint_ms", "scl"}
    assert all(r["practice"] == "False" and r["task"] == "pick_place" for r in first[1:])
    for row in rows:
        assert (row["study"], row["cohort"], row["success"], row["outcome"]) == ("demo", "main", "True", "complete")
        assert (row["resets_voluntary"], row["resets_involuntary"], row["mode_switches"]) == ("1", "1", "1")
        assert float(row["duration_s"]) == 2.0
        # 100 ticks in mode 0, then 50 in mode 1 and 50 in mode 2, at 100 Hz; SCL has one mode only.
        expected = [2.0, 0.0, 0.0] if row["condition"] == "scl" else [1.0, 0.5, 0.5]
        assert [round(float(row[f"mode_{k}_time_s"]), 6) for k in (1, 2, 3)] == expected
        for column in ("joystick_smoothness", "robot_smoothness", "joystick_ldlj", "robot_ldlj"):
            value = float(row[column])
            assert math.isfinite(value) and value < 0
        assert row["joystick_smoothness"] == row["joystick_sparc"] and row["robot_smoothness"] == row["robot_sparc"]
    joint = [r for r in rows if r["condition"] == "joint_ms"]
    assert all(float(r["mode_4_time_s"]) == 0.0 for r in joint)
    cartesian = [r for r in rows if r["condition"] == "cartesian_ms"]
    assert all(r["mode_4_time_s"] == "" for r in cartesian)  # a mode the map does not have


def test_smoothness_matches_the_analysis_functions(exported):
    from analysis.metrics import tick_metrics_by_trial

    ticks = pd.read_parquet(exported["out"] / "ticks.parquet")
    recomputed = tick_metrics_by_trial(ticks, fs=100.0)
    rows = pd.read_csv(exported["out"] / "trials.csv")
    merged = rows.merge(recomputed, on=["study", "participant", "cohort", "task", "condition", "trial"], suffixes=("", "_re"))
    assert len(merged) == len(rows)
    for column in ("joystick_sparc", "robot_sparc", "joystick_ldlj", "robot_ldlj", "mode_1_time_s"):
        assert (merged[column] - merged[f"{column}_re"]).abs().max() < 1e-9


def test_surveys_csv(exported):
    rows = read_csv(exported["out"] / "surveys.csv")
    assert tuple(rows[0]) == (*SURVEY_COLUMNS, "simulated")
    assert {row["simulated"] for row in rows} == {"False"}
    assert len(rows) == 90
    assert {r["instrument"] for r in rows} == {"competence", "nasa_tlx"}
    p1 = [r for r in rows if r["participant"] == "P0001"]
    assert {r["condition"] for r in p1} == {"cartesian_ms", "joint_ms", "scl"}
    tlx = [r["item"] for r in p1 if r["instrument"] == "nasa_tlx"][:6]
    assert tlx == ["mental", "physical", "temporal", "performance", "effort", "frustration"]
    assert all(r["task"] == "pick_place" for r in rows)


def test_instruments_json_carries_the_scheduled_instruments(exported):
    from server.protocols.instruments import get_instrument, instruments_from_document

    document = json.loads((exported["out"] / "instruments.json").read_text())
    assert document["format"] == 1
    instruments = instruments_from_document(document)
    rows = read_csv(exported["out"] / "surveys.csv")
    assert {i.export_name for i in instruments} == {r["instrument"] for r in rows}
    assert instruments == [get_instrument(i.name) for i in instruments]  # the registered definitions, whole


def test_analysis_scores_the_same_with_or_without_instruments_json(exported, tmp_path):
    """An export written before instruments.json existed is scored with the registered instruments."""
    import shutil

    from analysis.dataset import load_export

    old = tmp_path / "old_export"
    shutil.copytree(exported["out"], old)
    (old / "instruments.json").unlink()
    with_file, without = load_export(exported["out"]), load_export(old)
    pd.testing.assert_frame_equal(with_file.surveys.values, without.surveys.values)
    assert with_file.surveys.warnings == without.surveys.warnings
    assert {"competence.score", "nasa_tlx.raw"} <= set(with_file.surveys.values["metric"])


def test_ticks_parquet(exported):
    ticks = pd.read_parquet(exported["out"] / "ticks.parquet")
    assert list(ticks.columns[:7]) == ["study", "participant", "cohort", "task", "condition", "trial", "practice"]
    for column in ("t", "axis_0", "axis_1", "gripper_cmd", "button_mode", "mode", "q_0", "q_6", "qdot_0", "qdot_cmd_6",
                   "ee_x", "ee_qw", "gripper_pos"):
        assert column in ticks.columns
    assert len(ticks) == 2400 and ticks["mode"].dtype == "int64"
    assert sorted(ticks["participant"].unique()) == ["P0001", "P0002", "P0003"]
    per_trial = ticks.groupby(["participant", "task", "condition", "trial"]).size()
    assert set(per_trial) == {200}


def test_export_is_de_identified(exported):
    everything = "".join(
        p.read_bytes().decode("utf-8", errors="replace") for p in exported["out"].iterdir()
    )
    for e in exported["created"]:
        assert e.token not in everything
    assert "someone@example.org" not in everything
    assert "P0004" not in everything  # withdrawn


def test_interrupted_attempts_are_listed(exported):
    rows = read_csv(exported["out"] / "interrupted_trials.csv")
    assert [(r["participant"], r["task"], r["trial"], r["attempt"]) for r in rows] == [("P0005", "practice_blocks", "1", "1")]


def test_conditions_csv_is_the_blinding_key(exported):
    rows = read_csv(exported["out"] / "conditions.csv")
    assert {(r["block"], r["label"], r["condition"]) for r in rows} == {
        ("practice", "Practice", "cartesian_ms"), ("pick_place", "Interface A", "cartesian_ms"),
        ("pick_place", "Interface B", "joint_ms"), ("pick_place", "Interface C", "scl"),
    }


def test_readme_describes_every_column(exported):
    readme = (exported["out"] / "README").read_text()
    for column in [*TRIAL_COLUMNS, *SURVEY_COLUMNS, "mode_4_time_s", "simulated", "qdot_cmd_i", "obj_<name>_x"]:
        assert column in readme, column
    assert "SPARC" in readme


def test_export_is_audited(exported):
    entries = list(exported["db"].scalars(select(AuditEntry).where(AuditEntry.action == "study.export")))
    assert len(entries) == 1 and entries[0].actor == "tester"


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, cwd=cwd,
                            timeout=180, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    return result


def test_command_line_from_empty_database_to_export(tmp_path):
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    refused = run_cli("enroll", "demo", "--n", "1", "--db", url, cwd=tmp_path)
    assert refused.returncode == 2
    head = head_revision()
    assert f"is at schema revision (none), not {head}; run: teleop-study db upgrade --db {url}" in refused.stderr

    upgraded = run_cli("db", "upgrade", "--db", url, cwd=tmp_path)
    assert upgraded.returncode == 0 and upgraded.stdout.strip() == f"database {url} is at revision {head} (head)"

    user = run_cli("user", "create", "--db", url, "--username", "boss", "--role", "admin", cwd=tmp_path)
    assert user.returncode == 0 and "created admin account 'boss'" in user.stdout
    assert len(user.stdout.split("password (shown once): ")[1].strip()) == 20

    created = run_cli("study", "create", str(ROOT / "study_protocols" / "demo.yaml"), "--db", url, "--json", cwd=tmp_path)
    assert created.returncode == 0, created.stderr
    assert json.loads(created.stdout) == {"study_id": 1, "name": "demo", "seed": 20240601, "protocol_version": 1}

    enrolled = run_cli("enroll", "demo", "--n", "3", "--db", url, "--json", "--base-url", "https://lab.example", cwd=tmp_path)
    assert enrolled.returncode == 0, enrolled.stderr
    rows = json.loads(enrolled.stdout)
    assert [set(r) for r in rows] == [{"participant", "link", "cohort", "sequence"}] * 3
    assert [r["participant"] for r in rows] == ["P0001", "P0002", "P0003"]
    assert all(r["link"].startswith("https://lab.example/p/") for r in rows)

    exported = run_cli("export", "1", "--db", url, "--out", str(tmp_path / "export"), cwd=tmp_path)
    assert exported.returncode == 0, exported.stderr
    assert exported.stdout.startswith("exported study 'demo' to ")
    assert read_csv(tmp_path / "export" / "trials.csv") == []
    header = (tmp_path / "export" / "trials.csv").read_text().splitlines()[0]
    assert header == ",".join([*TRIAL_COLUMNS, "simulated"])


def test_a_real_control_loop_trial_exports_its_measures(sqlite_db, demo_study, tmp_path):
    """Drive the practice trial with the real control loop and check what the export makes of it."""
    from models import make_action_map
    from server.control.loop import Command, ControlLoop
    from server.services.enrolment import plan_of
    from server.services.runs import EventRecord
    from server.sim.scene import Scene

    db = sqlite_db
    study = demo_study(db)
    (e,) = enrolment.enroll(db, study, 1, actor="test", base_url="http://x")
    participant = enrolment.participant_by_token(db, e.token)
    runs.complete_step(db, participant, "consent", idempotency_key="real-consent")
    runs.complete_step(db, participant, "instructions", idempotency_key="real-instructions")
    step = plan_of(participant).step("practice.1")
    loop = ControlLoop(Scene(step.task, step.robot), make_action_map(step.map, step.robot, step.config), seed=3)
    trial = runs.begin_trial(db, participant, step.key, idempotency_key="real-trial", n_modes=loop.n_modes)

    loop.start_trial()  # what the input pump's start press does, before the first tick
    script = (
        [Command()] + [Command(axes=(0.0, 0.8))] * 60 + [Command(axes=(0.0, 0.8), mode=True)]
        + [Command(axes=(0.5, 0.0))] * 60 + [Command(reset=True)] + [Command(axes=(-0.5, 0.3))] * 77
    )
    stored, seq = 0, 0
    for index, command in enumerate(script):
        loop.tick(command)
        if len(loop.log) - stored >= 100 or index == len(script) - 1:  # flush in batches of 100 ticks
            batch = {name: values[stored:] for name, values in loop.ticks().items()}
            assert runs.append_ticks(db, trial, seq, batch)
            stored, seq = len(loop.log), seq + 1
    loop.end_trial("participant")
    events = [EventRecord(i, ev.t, ev.kind, ev.detail or None) for i, ev in enumerate(loop.events)]
    runs.end_trial(db, trial, end_reason="participant", duration_s=loop.status.trial_time_s,
                   outcome=loop.status.outcome or "failed", events=events)

    export_study(db, study, tmp_path / "real", actor="test")
    (row,) = read_csv(tmp_path / "real" / "trials.csv")
    assert (row["task"], row["condition"], row["practice"], row["success"]) == ("practice_blocks", "cartesian_ms", "True", "False")
    assert (row["mode_switches"], row["resets_voluntary"], row["resets_involuntary"]) == ("1", "1", "0")
    assert float(row["duration_s"]) == pytest.approx(2.0)  # 200 ticks at 100 Hz, the start tick included
    # The start tick and 60 more in mode 1; the switch takes effect on its own tick and the reset
    # keeps the mode, so 139 ticks in mode 2.
    modes = [float(row[f"mode_{k}_time_s"]) for k in (1, 2, 3)]
    assert modes == [pytest.approx(0.61), pytest.approx(1.39), 0.0]
    assert float(row["robot_sparc"]) < 0 and float(row["joystick_sparc"]) < 0
    ticks = pd.read_parquet(tmp_path / "real" / "ticks.parquet")
    assert len(ticks) == 200 and ticks["ee_x"].diff().abs().max() > 0  # the arm really moved
    assert [c for c in ticks.columns if c.startswith("obj_")]  # the task's objects are logged
