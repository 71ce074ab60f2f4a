"""The experimenter dashboard: login, roles, progress, live status and controls, demonstrations."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from starlette.websockets import WebSocketDisconnect

from server.live.input import encode_input
from server.services import accounts, membership, studies
from server.sim.demos import load_demos
from server.storage.tables import AuditEntry, Trial
from tests.test_web_participant import ORIGIN, PROTOCOL, pass_intro, participant_row, status_until
from tests.e2e.support import build_app, create_study, make_settings

PASSWORD = "correct horse battery staple"


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    settings = make_settings(tmp_path_factory.mktemp("dash"))
    app = build_app(settings)
    with TestClient(app) as client:
        people = create_study(app, PROTOCOL, 2, "http://testserver")
        with app.state.session_factory() as db:
            accounts.create_user(db, username="erin", role="experimenter", password=PASSWORD, actor="test")
            accounts.create_user(db, username="ana", role="analyst", password=PASSWORD, actor="test")
            study = studies.get_study(db, 1)
            for username, role in (("erin", "experimenter"), ("ana", "analyst")):
                membership.set_member(db, study, username=username, role=role, actor="test")
        yield client, app, people


def login(client, username: str) -> None:
    client.cookies.clear()
    response = client.post("/dashboard/login", data={"username": username, "password": PASSWORD},
                           headers=ORIGIN, follow_redirects=False)
    assert response.status_code == 303
    cookie = response.headers["set-cookie"]
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie


def test_everything_needs_a_login(dash):
    client, _app, _people = dash
    client.cookies.clear()
    assert client.get("/dashboard", follow_redirects=False).headers["location"] == "/dashboard/login"
    assert client.get("/dashboard/live/1/status").status_code == 401
    assert client.post("/dashboard/live/1/abort", headers=ORIGIN).status_code == 401
    with pytest.raises(WebSocketDisconnect):
        with client.websocket_connect("/dashboard/live/1/viewer", headers=ORIGIN):
            pass
    response = client.post("/dashboard/login", data={"username": "erin", "password": "wrong password"}, headers=ORIGIN)
    assert response.status_code == 401 and "Wrong username or password." in response.text


def test_the_login_form_pauses_after_repeated_failures(dash):
    client, app, _ = dash
    client.cookies.clear()
    for _ in range(5):
        response = client.post("/dashboard/login", data={"username": "ana", "password": "nope"}, headers=ORIGIN)
        assert response.status_code == 401 and "Wrong username or password." in response.text
    response = client.post("/dashboard/login", data={"username": "ana", "password": PASSWORD}, headers=ORIGIN,
                           follow_redirects=False)
    assert response.status_code == 429 and "Too many failed logins; try again in 15 minute(s)." in response.text
    app.state.login_throttle.succeeded("ana", "testclient")  # let the other tests log in as ana


def test_the_study_page_lists_progress_and_enrols_with_links_shown_once(dash):
    client, app, people = dash
    login(client, "erin")
    overview = client.get("/dashboard").text
    assert "web_e2e" in overview and "Live sessions" in overview
    page = client.get("/dashboard/studies/1").text
    assert page.count("<td>Consent</td>") == 2  # both enrolled, neither started
    response = client.post("/dashboard/studies/1/enrol", data={"n": "2"}, headers=ORIGIN, follow_redirects=False)
    assert response.status_code == 303
    shown = response.headers["location"]
    assert re.fullmatch(r"/dashboard/studies/1/links/[A-Za-z0-9_-]{22}", shown)
    links = re.findall(r"/p/[A-Za-z0-9_-]{32}", client.get(shown).text)
    assert len(set(links)) == 2
    # Reloading the page shows the same links and enrols nobody.
    assert re.findall(r"/p/[A-Za-z0-9_-]{32}", client.get(shown).text) == links
    assert client.get("/dashboard/studies/1").text.count("<td>Consent</td>") == 4
    # Only the account that issued them sees them.
    login(client, "ana")
    assert client.get(shown).status_code == 404
    # A cross-site form cannot enrol.
    assert client.post("/dashboard/studies/1/enrol", data={"n": "1"}, headers={"origin": "https://evil.example"}).status_code == 403


def test_live_status_shows_the_real_condition_and_input_and_controls_work(dash):
    client, app, people = dash
    token = people[0].token
    pass_intro(client, token)
    participant = participant_row(app, token)
    with client.websocket_connect(f"/p/{token}/input", headers=ORIGIN) as ws:
        status_until(ws, lambda s: s["state"] == "ready")
        ws.send_text(encode_input(1, (0, 0), start=True))
        ws.send_text(encode_input(2, (0.25, -0.5), 0.75))
        status_until(ws, lambda s: s["state"] == "running")
        login(client, "ana")
        status = client.get(f"/dashboard/live/{participant.id}/status").json()
        assert (status["state"], status["map"], status["task"]) == ("running", "cartesian_ms", "practice_blocks")
        assert status["input"]["axes"] == [0.25, -0.5] and status["input"]["trigger"] == 0.75
        assert "watch" in client.get("/dashboard").text
        # Analysts look but do not touch.
        assert client.post(f"/dashboard/live/{participant.id}/abort", headers=ORIGIN).status_code == 403
        login(client, "erin")
        assert client.post(f"/dashboard/live/{participant.id}/reset", headers=ORIGIN).json() == {"ok": True, "action": "reset"}
        assert client.post(f"/dashboard/live/{participant.id}/abort", headers=ORIGIN).json()["action"] == "abort"
        final = status_until(ws, lambda s: s.get("last_end", {}).get("saved"))
        assert final["last_end"]["reason"] == "aborted" and not final["last_end"]["interrupted"]
        assert client.post(f"/dashboard/live/{participant.id}/abort", headers=ORIGIN).json() == {"detail": "no trial is running"}
    with app.state.session_factory() as db:
        trial = db.scalars(select(Trial).where(Trial.participant_id == participant.id)).one()
        assert (trial.status, trial.end_reason) == ("completed", "aborted")
        # The experimenter's controls are in the audit log (the refused ones are not).
        audited = db.execute(
            select(AuditEntry.actor, AuditEntry.action, AuditEntry.study_id, AuditEntry.detail)
            .where(AuditEntry.action.like("live.%")).order_by(AuditEntry.id)
        ).all()
        assert [tuple(row) for row in audited] == [
            ("user:erin", "live.reset", participant.study_id, {"participant": participant.code}),
            ("user:erin", "live.abort", participant.study_id, {"participant": participant.code}),
        ]


def test_demonstrations_recorded_in_the_browser_feed_training(dash):
    client, app, _people = dash
    login(client, "erin")
    assert client.post("/dashboard/demos/start", data={"task": "nope"}, headers=ORIGIN).status_code == 422
    response = client.post("/dashboard/demos/start", data={"task": "pick_place"}, headers=ORIGIN, follow_redirects=False)
    assert response.status_code == 303
    assert client.get("/dashboard/demos/status").json()["map"] == "cartesian_ms"
    with client.websocket_connect("/dashboard/demos/input", headers=ORIGIN) as ws:
        for episode in range(2):
            while client.get("/dashboard/demos/status").json()["state"] != "ready":
                time.sleep(0.05)
            ws.send_text(encode_input(1, (0, 0), start=True))
            ws.send_text(encode_input(2, (0, 0)))
            for seq in range(80):
                ws.send_text(encode_input(3 + seq, (0.6, 0.6) if episode == 0 else (-0.6, 0.3)))
                time.sleep(0.01)
            ws.send_text(encode_input(200, (0, 0), start=True))
            ws.send_text(encode_input(201, (0, 0)))
            deadline = time.monotonic() + 10
            while (status := client.get("/dashboard/demos/status").json())["episodes"] < episode + 1:
                assert time.monotonic() < deadline, status
                time.sleep(0.05)
    response = client.post("/dashboard/demos/save", headers=ORIGIN, follow_redirects=False)
    saved = Path(unquote(response.headers["location"].split("saved=", 1)[1]))
    demos = load_demos(saved)
    assert (demos.source, demos.task, demos.robot, len(demos.episodes)) == ("browser", "pick_place", "panda", 2)
    q, qdot, index = demos.stacked()
    assert q.shape[1] == 7 and np.isfinite(qdot).all() and set(index.tolist()) == {0, 1}
    # qdot is the Euler increment between consecutive states (what the maps are trained on).
    episode = demos.episodes[0]
    np.testing.assert_allclose(episode.q[1:], episode.q[:-1] + 0.01 * episode.qdot[:-1], atol=1e-9)
    assert np.abs(episode.qdot).max() > 0.05
    manifest = json.loads((saved / "manifest.json").read_text())
    assert manifest["tick_rate_hz"] == 100.0
    client.post("/dashboard/demos/stop", headers=ORIGIN)


def test_simulated_participants_are_marked_in_the_live_views(dash):
    from server.services import enrolment
    from server.storage.tables import Participant, Study

    client, app, people = dash
    with app.state.session_factory() as db:
        study = db.get(Study, db.get(Participant, participant_row(app, people[0].token).id).study_id)
        (robot,) = enrolment.enroll(db, study, 1, actor="test", base_url="http://testserver", simulated=True)
    pass_intro(client, robot.token)
    simulated = participant_row(app, robot.token)
    with client.websocket_connect(f"/p/{robot.token}/input", headers=ORIGIN) as ws:
        status_until(ws, lambda s: s["state"] == "ready")
        login(client, "erin")
        overview = client.get("/dashboard").text
        row = re.search(rf"<tr><td>{simulated.code}(.*?)</tr>", overview, re.S)
        assert row is not None and 'class="pill">simulated</span>' in row.group(1)
        assert "simulated</span>" in client.get(f"/dashboard/live/{simulated.id}").text
        assert f"<tr><td>{simulated.code}" in client.get("/dashboard/sessions").text
        # The live sessions of a study are not shown to an experimenter who is not its member.
        with app.state.session_factory() as db:
            accounts.create_user(db, username="xena", role="experimenter", password=PASSWORD, actor="test")
        login(client, "xena")
        for page in ("/dashboard", "/dashboard/sessions"):
            assert f"<tr><td>{simulated.code}" not in client.get(page).text, page
    # A person is never marked.
    person = participant_row(app, people[0].token)
    assert "simulated</span>" not in client.get(f"/dashboard/live/{person.id}").text


def test_malformed_requests_get_a_clear_4xx_not_a_server_error(dash):
    """Each of these once answered 500."""
    client, app, people = dash
    login(client, "erin")
    huge = 10**23
    for path in (f"/dashboard/studies/{huge}", f"/dashboard/live/{huge}", f"/dashboard/live/{huge}/status"):
        response = client.get(path)
        assert response.status_code == 422, (path, response.status_code)
    with app.state.session_factory() as db:
        user = accounts.authenticate(db, username="erin", password=PASSWORD)
        token, _ = accounts.issue_token(db, user, ttl_s=60)
    for ref in (str(huge), "²", "0"):
        response = client.get(f"/api/studies/{ref}", headers={"Authorization": f"Bearer {token}"})
        assert response.status_code == 404 and "no study" in response.json()["detail"], (ref, response.text)
    fields = "&".join(f"f{i}=x" for i in range(300))
    response = client.post("/dashboard/studies/1/enrol", content=fields, headers={
        **ORIGIN, "content-type": "application/x-www-form-urlencoded"})
    assert response.status_code == 400 and response.json()["detail"] == "the form has more than 50 fields"
    response = client.post(f"/p/{people[1].token}/consent", content=fields, headers={
        **ORIGIN, "content-type": "application/x-www-form-urlencoded"})
    assert response.status_code == 400 and response.json()["detail"] == "the form has more than 200 fields"
    assert client.get("/static/web/dashboard.js").status_code == 404


def test_link_management_needs_an_experimenter_and_a_known_participant(dash):
    client, _app, people = dash
    login(client, "ana")
    assert client.post(f"/dashboard/studies/1/participants/{people[1].code}/reissue", headers=ORIGIN).status_code == 403
    login(client, "erin")
    assert client.post("/dashboard/studies/1/participants/P9999/withdraw", headers=ORIGIN).status_code == 404
    response = client.post(f"/dashboard/studies/1/participants/{people[1].code}/delete", headers=ORIGIN)
    assert response.status_code == 404 and "unknown action &#39;delete&#39;; actions: reissue, withdraw" in response.text
    assert client.post("/dashboard/studies/1/export", headers={"origin": "https://evil.example"}).status_code == 403


def test_participant_routes_pass_the_same_gate_as_study_routes(dash):
    client, _app, _people = dash
    client.cookies.clear()
    for path in ("/dashboard/live/99999", "/dashboard/live/99999/viewer/", "/dashboard/studies/1/links/x"):
        assert client.get(path, follow_redirects=False).headers["location"] == "/dashboard/login", path
    login(client, "erin")
    response = client.get("/dashboard/live/99999")
    assert response.status_code == 404 and "There is no participant 99999." in response.text
    assert client.get("/dashboard/live/99999/viewer/").status_code == 404
    assert client.post("/dashboard/live/99999/abort", headers=ORIGIN).status_code == 404
    assert client.get("/dashboard/studies/99999").status_code == 404
    response = client.get("/dashboard/studies/1/links/not-a-batch")
    assert response.status_code == 404 and "These links are no longer shown" in response.text


def test_the_api_export_includes_test_runs_only_when_asked(dash):
    import io
    import zipfile

    from server.services import enrolment
    from server.storage.tables import Study

    client, app, _people = dash
    with app.state.session_factory() as db:
        run = enrolment.enroll_test_run(db, db.get(Study, 1), actor="test", base_url="http://testserver")
    login(client, "erin")
    listed = {row["participant"]: row["test_run"] for row in client.get("/api/studies/1/participants").json()}
    assert listed[run.participant] is True and listed["P0001"] is False

    def manifest(query: str) -> dict:
        response = client.post(f"/api/studies/1/export{query}", headers=ORIGIN)
        with zipfile.ZipFile(io.BytesIO(response.content)) as zipped:
            return json.loads(zipped.read("web_e2e/manifest.json"))

    assert (manifest("")["test_runs"], manifest("")["test_runs_excluded"]) == ([], 1)
    assert manifest("?include_test_runs=true")["test_runs"] == [run.participant]
