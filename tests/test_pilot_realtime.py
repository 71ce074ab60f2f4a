"""The realtime pilot: simulated participants drive a running server over the browser's path, and the
server's timing of every trial is stored; what they perceive of the session (RemoteWorld)."""

from __future__ import annotations

import csv
import json
import time

import numpy as np
import pytest
from sqlalchemy import select

from models import make_action_map
from server.cli import main
from server.control.loop import ControlLoop
from server.live.input import encode_input
from server.live.trial import TrialSpec
from server.control.simulated_participant import LoopWorld
from server.pilot.realtime import PRESS_CONFIRM_S, RemoteWorld, run_realtime_pilot
from server.services import enrolment, studies
from server.sim.scene import Scene
from server.storage.tables import Participant, SurveySubmission, Trial
from tests.e2e.support import ServerThread, build_app, free_port, make_settings

PROTOCOL = """
schema_version: 1
name: realtime_test
title: Realtime pilot test
robot: panda
seed: 5
consent: Test consent.
instructions: Test instructions.
blocks:
  - id: main
    task: pick_place
    conditions:
      - map: cartesian_ms
        config: {mode_set: xy_zyaw_rollpitch}
        n_modes: 3
    test: {trials: 1, time_limit_s: 45}
    surveys:
      instruments: [competence]
      when: after_condition
"""


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("realtime")
    port = free_port()
    settings = make_settings(tmp, port=port)
    protocol = tmp / "realtime_test.yaml"
    protocol.write_text(PROTOCOL)
    app = build_app(settings)
    with ServerThread(app, port) as server:
        yield server, settings, protocol


def test_simulated_participants_run_a_protocol_over_the_browser_path(served, tmp_path):
    server, settings, protocol = served
    report = run_realtime_pilot(
        protocol, participants=2, seed=1, db_url=settings.database_url, server_url=server.url,
        checkpoint_dir=settings.checkpoint_dir,
    )
    assert len(report.participants) == 2
    assert report.success_by_condition.get("cartesian_ms", 0) > 0, report.records
    with server.app.state.session_factory() as db:
        people = db.scalars(select(Participant).where(Participant.study_id == report.study_id)).all()
        assert [p.status for p in people] == ["completed", "completed"]
        assert all(p.simulated for p in people)
        trials = db.scalars(select(Trial).where(Trial.participant_id.in_([p.id for p in people]))).all()
        completed = [t for t in trials if t.status == "completed"]
        assert len(completed) == 2
        for trial in completed:
            # The server's own pacing record: one tick per 10 ms of trial time, and a real-time factor.
            timing = trial.timing
            assert timing["ticks"] == pytest.approx(trial.duration_s * 100, abs=3)
            assert timing["missed_ticks"] >= 0 and timing["skipped_ticks"] >= 0
            assert timing["real_time_factor"] > 0 and timing["rate_hz"] == 100.0
            assert timing["wall_s"] == pytest.approx(trial.duration_s, rel=0.5)
        surveys = db.scalars(select(SurveySubmission).where(SurveySubmission.participant_id.in_([p.id for p in people]))).all()
        assert len({s.participant_id for s in surveys}) == 2, "each participant's survey went through the form post"
    load = report.load
    assert load["trials_completed"] == 2 and load["trials_with_timing"] == len(trials)
    assert load["ticks"] == sum(t.timing["ticks"] for t in trials)
    assert load["input_to_pose_server"]["n"] > 0, "moves from rest were timed at the server"
    assert load["input_to_pose_client"]["n"] > 0, "moves from rest were seen in the viewer's frames"
    for record in report.records:
        assert record.observations > 10 and record.viewer_frames > 10 and record.messages_sent > 100
        assert record.subgoals_reached >= 1 and record.mode_presses >= 1
    # The analyst sees each trial's timing in the export, beside the participant being simulated.
    from server.services.export import export_study
    from server.storage.tables import Study

    with server.app.state.session_factory() as db:
        export_study(db, db.get(Study, report.study_id), tmp_path / "export", actor="test")
    with open(tmp_path / "export" / "trials.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    codes = {p.id: p.code for p in people}
    stored = {codes[t.participant_id]: t.timing for t in completed}
    assert len(rows) == 2
    for row in rows:
        timing = stored[row["participant"]]
        assert int(row["missed_ticks"]) == timing["missed_ticks"]
        assert float(row["real_time_factor"]) == pytest.approx(timing["real_time_factor"])
        assert row["simulated"] == "True"


def test_only_simulated_participants_receive_the_observation(served):
    server, settings, _ = served
    from server.protocols import parse_protocol

    source = PROTOCOL.replace("name: realtime_test", "name: observation_test")
    with server.app.state.session_factory() as db:
        study = studies.create_study(db, parse_protocol(source), source, actor="test")
        person = enrolment.enroll(db, study, 1, actor="test", base_url=server.url)[0]
        robot = enrolment.enroll(db, study, 1, actor="test", base_url=server.url, simulated=True)[0]
    import httpx
    import websockets.sync.client

    seen = {}
    origin = {"Origin": server.url}
    for name, entry in (("person", person), ("simulated", robot)):
        token = entry.token
        httpx.post(f"{server.url}/p/{token}/consent", data={"step": "consent", "agree": "yes"}, headers=origin)
        httpx.post(f"{server.url}/p/{token}/instructions", data={"step": "instructions"}, headers=origin)
        ws_url = server.url.replace("http", "ws", 1) + f"/p/{token}/input"
        with websockets.sync.client.connect(ws_url, additional_headers=origin) as ws:
            ws.send(encode_input(1, (0, 0)))
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and name not in seen:
                message = json.loads(ws.recv(timeout=5))
                if message["type"] == "status" and message["status"].get("state") == "ready":
                    seen[name] = message["status"]
    assert "observation" not in seen["person"], "a person's browser must not receive the observation"
    observation = seen["simulated"]["observation"]
    assert len(observation["q"]) == 7 and len(observation["q_target"]) == 7
    assert isinstance(observation["episode_seed"], int)


def test_remote_world_sees_the_same_plan_and_pose_as_the_loop():
    spec = TrialSpec(key="k", task="pick_place", map="cartesian_ms", seed=11)
    scene = Scene("pick_place")
    loop = ControlLoop(scene, make_action_map("cartesian_ms", scene.robot_name), seed=11)
    local = LoopWorld(loop)
    remote = RemoteWorld(spec, rate_hz=30.0)
    q = np.asarray(scene.arm_q(), dtype=float)
    remote.update({"state": "ready", "mode": 0, "n_modes": 3, "observation": {
        "q": q.tolist(), "q_target": loop.q_target.tolist(), "episode_seed": loop.episode_seed}})
    assert remote.observed and remote.episode_seed == local.episode_seed
    plan_local = local.plan(np.random.default_rng([loop.episode_seed, 3]))
    plan_remote = remote.plan(np.random.default_rng([loop.episode_seed, 3]))
    assert len(plan_local) == len(plan_remote) > 2
    for a, b in zip(plan_local, plan_remote):
        np.testing.assert_allclose(a.position, b.position, atol=1e-9)
        assert a.gripper == b.gripper
    for got, want in zip(remote.ee_pose(), local.ee_pose()):
        np.testing.assert_allclose(got, want, atol=1e-6)


def test_remote_world_counts_mode_presses_until_the_status_shows_them():
    now = [0.0]
    remote = RemoteWorld(TrialSpec(key="k", task="pick_place", map="cartesian_ms"), clock=lambda: now[0])
    remote.update({"state": "running", "mode": 0, "n_modes": 3})
    remote.note_mode_press()
    remote.note_mode_press()
    assert remote.mode == 2, "two presses sent, none shown yet"
    now[0] = 0.2
    remote.update({"state": "running", "mode": 1, "n_modes": 3})
    assert remote.mode == 2, "one press shown, one still on its way"
    now[0] = 0.3
    remote.update({"state": "running", "mode": 2, "n_modes": 3})
    assert remote.mode == 2
    remote.note_mode_press()  # this one is lost: the status never shows it
    now[0] = 0.3 + PRESS_CONFIRM_S + 0.1
    remote.update({"state": "running", "mode": 2, "n_modes": 3})
    assert remote.mode == 2


def test_the_cli_names_a_missing_server_and_a_misplaced_url(tmp_path, capsys):
    protocol = tmp_path / "p.yaml"
    protocol.write_text(PROTOCOL)
    db = f"sqlite:///{tmp_path / 'pilot.db'}"
    url = f"http://127.0.0.1:{free_port()}"
    code = main(["pilot", str(protocol), "--participants", "1", "--seed", "0", "--db", db, "--realtime", "--url", url])
    assert code == 2
    err = capsys.readouterr().err
    assert f"no server answers at {url}" in err and f"teleop-study serve --db {db}" in err
    code = main(["pilot", str(protocol), "--participants", "1", "--seed", "1", "--db", db, "--url", url])
    assert code == 2 and "--url is for --realtime runs" in capsys.readouterr().err


def test_the_cli_names_a_server_on_another_database(served, tmp_path, capsys):
    server, _, _ = served
    protocol = tmp_path / "p.yaml"
    protocol.write_text(PROTOCOL)
    db = f"sqlite:///{tmp_path / 'other.db'}"
    code = main(["pilot", str(protocol), "--participants", "1", "--seed", "0", "--db", db, "--realtime",
                 "--url", server.url, "--json"])
    assert code == 2
    assert "serves another database" in capsys.readouterr().err


def test_the_benchmark_serves_the_protocol_in_a_process_of_its_own(tmp_path):
    from server.bench.pilot import benchmark

    protocol = tmp_path / "bench.yaml"
    protocol.write_text(PROTOCOL.replace("name: realtime_test", "name: bench_test"))
    result = benchmark(protocol, participants=1, seed=3)
    load = result["load"]
    assert result["participants"] == 1 and load["participants"] == 1
    assert load["trials_completed"] == 1 and load["trials_with_timing"] == 1
    assert load["ticks"] > 100 and 0 <= load["missed_ticks"] <= load["ticks"]
    assert load["missed_in_first_second"] + load["missed_in_last_second"] <= load["missed_ticks"]
    assert load["real_time_factor"]["min"] > 0
    assert load["input_to_pose_server"]["n"] > 0 and load["client_send_lag"]["n"] > 100


def test_a_server_without_room_for_every_participant_is_named_busy(tmp_path):
    from server.pilot.realtime import RealtimePilotError

    port = free_port()
    settings = make_settings(tmp_path, port=port, max_live_sessions=1)
    protocol = tmp_path / "busy.yaml"
    protocol.write_text(PROTOCOL.replace("name: realtime_test", "name: busy_test"))
    with ServerThread(build_app(settings), port) as server:
        with pytest.raises(RealtimePilotError, match="the server refused the trial: The server is busy"):
            run_realtime_pilot(protocol, participants=2, seed=0, db_url=settings.database_url,
                               server_url=server.url, checkpoint_dir=settings.checkpoint_dir)
