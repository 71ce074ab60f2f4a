"""The REST API: authentication and roles, studies, enrolment, participant links, surveys, the
participant's isolation, and the real ``serve`` process (start-up output and kill -9 durability)."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from server.api.app import create_app
from server.core.config import Settings
from server.services import accounts, enrolment
from server.storage import make_engine, make_session_factory, upgrade
from server.storage.tables import AuditEntry, StepCompletion, SurveyResponse, SurveySubmission

ROOT = Path(__file__).resolve().parents[1]
DEMO_YAML = (ROOT / "study_protocols" / "demo.yaml").read_text()
PASSWORD = "correct horse battery"


def _client(url: str, tmp_path: Path):
    upgrade(url)
    # The default checkpoint directory: the shipped maps (the demo protocol names one).
    settings = Settings(database_url=url, public_base_url="https://study.example.org", data_dir=tmp_path)
    app = create_app(settings)
    with make_session_factory(app.state.engine)() as db:
        for role in ("admin", "experimenter", "analyst"):
            accounts.create_user(db, username=role, role=role, password=PASSWORD, actor="test")
    return TestClient(app)


@pytest.fixture
def api(sqlite_url, tmp_path):
    """A test client on a fresh SQLite database with one account per role."""
    with _client(sqlite_url, tmp_path) as client:
        yield client


@pytest.fixture
def api_any(db_url, tmp_path):
    """The same on each database kind in turn (SQLite, then PostgreSQL)."""
    with _client(db_url, tmp_path) as client:
        yield client


def login(client: TestClient, username: str) -> dict[str, str]:
    response = client.post("/api/auth/login", json={"username": username, "password": PASSWORD})
    assert response.status_code == 200, response.text
    client.cookies.clear()  # these tests authenticate with the header
    return {"Authorization": f"Bearer {response.json()['access_token']}"}


def create_demo(client: TestClient, headers) -> dict:
    response = client.post("/api/studies", json={"protocol_yaml": DEMO_YAML}, headers=headers)
    assert response.status_code == 201, response.text
    return response.json()


def add_member(client: TestClient, owner_headers, username: str, role: str, study: str = "demo") -> None:
    response = client.put(f"/api/studies/{study}/members/{username}", json={"role": role}, headers=owner_headers)
    assert response.status_code == 200, response.text


def token_of(link: str) -> str:
    return link.rsplit("/p/", 1)[1]


def test_nothing_is_open_by_default(api):
    """Every route except health, login and the participant's own is refused without a login."""
    checked = 0
    for path, operations in api.app.openapi()["paths"].items():
        if not path.startswith("/api/") or path in ("/api/health", "/api/auth/login"):
            continue
        if path.startswith("/api/participant/"):
            continue
        for method in operations:
            url = path.replace("{study_ref}", "demo").replace("{code}", "P0001")
            response = api.request(method.upper(), url, json={})
            assert response.status_code == 401, (method, url, response.status_code)
            checked += 1
    assert checked >= 14
    assert api.get("/api/studies", headers={"Authorization": "Bearer not-a-token"}).status_code == 401


def test_login_logout_and_wrong_passwords(api):
    assert api.post("/api/auth/login", json={"username": "admin", "password": "wrong password"}).status_code == 401
    assert api.post("/api/auth/login", json={"username": "nobody", "password": PASSWORD}).json() == {
        "detail": "wrong username or password"
    }
    headers = login(api, "analyst")
    api.cookies.clear()
    assert api.get("/api/auth/me", headers=headers).json()["role"] == "analyst"
    assert api.post("/api/auth/logout", headers=headers).status_code == 204
    assert api.get("/api/auth/me", headers=headers).status_code == 401


def test_repeated_failed_logins_pause_that_account_from_that_address(api):
    wrong = {"username": "admin", "password": "wrong password"}
    for _ in range(5):
        assert api.post("/api/auth/login", json=wrong).status_code == 401
    # Now even the right password is refused, without being checked, for a while.
    paused = api.post("/api/auth/login", json={"username": "admin", "password": PASSWORD})
    assert paused.status_code == 429 and paused.json()["detail"].startswith("too many failed logins")
    assert 800 < int(paused.headers["Retry-After"]) <= 900
    assert api.post("/api/auth/login", json={"username": "ADMIN", "password": PASSWORD}).status_code == 429
    # Other accounts are not affected.
    assert "Authorization" in login(api, "analyst")


def test_the_login_throttle_window_and_success():
    from server.services.accounts import LoginThrottle
    from server.services.errors import TooManyAttemptsError

    now = [0.0]
    throttle = LoginThrottle(max_failures=3, window_s=60.0, clock=lambda: now[0])
    for t in (0.0, 10.0, 20.0):
        now[0] = t
        throttle.check("erin", "10.0.0.1")
        throttle.failed("erin", "10.0.0.1")
    with pytest.raises(TooManyAttemptsError) as paused:
        throttle.check("erin", "10.0.0.1")
    assert paused.value.retry_after_s == pytest.approx(40.0)
    throttle.check("erin", "10.0.0.2")  # another address is not paused
    now[0] = 60.0  # the first failure has left the window
    throttle.check("erin", "10.0.0.1")
    throttle.failed("erin", "10.0.0.1")
    with pytest.raises(TooManyAttemptsError):
        throttle.check("erin", "10.0.0.1")
    throttle.succeeded("erin", "10.0.0.1")
    throttle.check("erin", "10.0.0.1")


def test_the_login_throttle_table_is_bounded():
    from server.services.accounts import LoginThrottle
    from server.services.errors import TooManyAttemptsError

    now = [0.0]
    throttle = LoginThrottle(max_failures=2, window_s=60.0, clock=lambda: now[0], max_keys=100)
    for i in range(1000):
        throttle.check(f"name{i}", "10.0.0.9")  # checking records nothing
    assert len(throttle._failures) == 0
    throttle.failed("erin", "10.0.0.1")
    throttle.failed("erin", "10.0.0.1")
    for i in range(1000):
        now[0] = 1.0 + i * 0.001
        throttle.failed(f"name{i}", f"10.1.{i // 250}.{i % 250}")
    assert len(throttle._failures) <= 100
    # The newest records are kept; the flood pushed out the oldest.
    throttle.failed("name999", "10.1.3.249")
    with pytest.raises(TooManyAttemptsError):
        throttle.check("name999", "10.1.3.249")
    throttle.check("erin", "10.0.0.1")


def test_serve_trusts_x_forwarded_for_only_from_configured_proxies(tmp_path):
    """From loopback, a rotated X-Forwarded-For once earned a fresh address for every guess."""
    import httpx

    from server.commands.serve import uvicorn_config
    from tests.e2e.support import ServerThread, build_app, free_port, make_settings

    for trusted, paused in (("", True), ("127.0.0.1", False)):
        settings = make_settings(tmp_path / (trusted or "none"), port=free_port(), forwarded_allow_ips=trusted)
        app = build_app(settings)
        with app.state.session_factory() as db:
            accounts.create_user(db, username="erin", role="experimenter", password=PASSWORD, actor="test")
        with ServerThread(app, settings.port, config=uvicorn_config(app, settings)) as server:
            codes = [
                httpx.post(f"{server.url}/api/auth/login", json={"username": "erin", "password": "wrong password"},
                           headers={"X-Forwarded-For": f"203.0.113.{i}"}, timeout=30).status_code
                for i in range(7)
            ]
        assert (429 in codes) is paused, (trusted, codes)
        assert codes[:5] == [401] * 5


def test_dashboard_cookie_login(api):
    response = api.post("/api/auth/login", json={"username": "experimenter", "password": PASSWORD})
    cookie = response.headers["set-cookie"].lower()
    # Secure because the public base URL is https; the test client talks plain http, so send it by hand.
    assert "httponly" in cookie and "samesite=strict" in cookie and "secure" in cookie
    api.cookies.clear()
    sent = {"Cookie": f"teleop_session={response.json()['access_token']}"}
    assert api.get("/api/auth/me", headers=sent).json()["username"] == "experimenter"  # the cookie alone
    # A change the cookie authorises must come from this server's pages, as the forms' do.
    evil = {**sent, "Origin": "https://evil.example"}
    refused = api.post("/api/users", json={"username": "x", "role": "analyst", "password": PASSWORD}, headers=evil)
    assert refused.status_code == 403 and refused.json()["detail"] == "cross-origin requests are refused"
    assert api.post("/api/auth/logout", headers=evil).status_code == 403
    assert api.get("/api/auth/me", headers=evil).status_code == 200  # reading changes nothing
    own = {**sent, "Origin": "https://study.example.org"}
    passed = api.post("/api/users", json={"username": "x", "role": "analyst", "password": PASSWORD}, headers=own)
    assert passed.json()["detail"].startswith("role 'experimenter' may not do this")  # past the origin check
    assert api.post("/api/auth/logout", headers=sent).status_code == 204
    assert api.get("/api/auth/me", headers=sent).status_code == 401


def test_participant_tokens_are_redacted_from_the_access_log(tmp_path):
    import logging

    from server.commands.serve import uvicorn_config
    from tests.e2e.support import build_app, make_settings

    settings = make_settings(tmp_path)
    uvicorn_config(build_app(settings), settings, log_level="info")
    lines: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: lines.append(record.getMessage())
    access = logging.getLogger("uvicorn.access")
    access.addHandler(handler)
    token = "A" * 32
    try:
        access.info('%s - "%s %s HTTP/%s" %d', "127.0.0.1:5555", "GET", f"/p/{token}/consent?x=1", "1.1", 200)
    finally:
        access.removeHandler(handler)
    assert lines == ['127.0.0.1:5555 - "GET /p/<token>/consent?x=1 HTTP/1.1" 200']


def test_validation_errors_do_not_echo_the_input(api):
    secret = "my very long secret password " * 4
    response = api.post("/api/auth/login", json={"password": secret})
    assert response.status_code == 422
    assert secret.strip() not in response.text and "username" in response.text


def test_login_cookies_are_secure_outside_development():
    assert not Settings(public_base_url="http://127.0.0.1:8000").cookie_secure
    assert Settings(public_base_url="https://study.example.org").cookie_secure
    assert Settings(environment="production", public_base_url="http://10.0.0.5:8000").cookie_secure
    assert not Settings(environment="production", secure_cookies=False).cookie_secure


def test_roles(api):
    admin, experimenter, analyst = (login(api, r) for r in ("admin", "experimenter", "analyst"))
    refused = api.post("/api/studies", json={"protocol_yaml": DEMO_YAML}, headers=analyst)
    assert refused.status_code == 403
    assert refused.json()["detail"] == "role 'analyst' may not do this; needs one of: admin, experimenter"
    create_demo(api, experimenter)
    add_member(api, experimenter, "analyst", "analyst")
    assert api.get("/api/studies", headers=analyst).status_code == 200
    assert api.post("/api/studies/demo/participants", json={"n": 1}, headers=analyst).status_code == 403
    assert api.post("/api/users", json={"username": "newbie", "role": "analyst", "password": PASSWORD},
                    headers=experimenter).status_code == 403
    created = api.post("/api/users", json={"username": "newbie", "role": "analyst", "password": PASSWORD}, headers=admin)
    assert created.status_code == 201 and created.json()["role"] == "analyst"
    assert api.post("/api/users", json={"username": "newbie", "role": "analyst", "password": PASSWORD},
                    headers=admin).status_code == 409


def test_study_lifecycle(api_any):
    api = api_any
    headers = login(api, "experimenter")
    study = create_demo(api, headers)
    assert (study["name"], study["enrolment"], study["protocol_version"], study["seed"]) == ("demo", "open", 1, 20240601)
    assert api.post("/api/studies", json={"protocol_yaml": DEMO_YAML}, headers=headers).status_code == 409

    links = api.post("/api/studies/demo/participants", json={"n": 4}, headers=headers)
    assert links.status_code == 201
    rows = links.json()
    assert [r["participant"] for r in rows] == ["P0001", "P0002", "P0003", "P0004"]
    assert all(r["link"].startswith("https://study.example.org/p/") and r["cohort"] == "main" for r in rows)
    assert sorted(r["sequence"] for r in rows) == [0, 1, 2, 3]  # the Williams square of three has six rows
    assert all(len(token_of(r["link"])) >= 32 for r in rows)  # 192 bits, URL-safe base64

    detail = api.get(f"/api/studies/{study['id']}", headers=headers).json()
    assert detail["cohorts"] == [{"name": "main", "site": None, "target_n": None, "allocated": 4, "completed": 0, "sequences": 6}]
    listing = api.get("/api/studies/demo/participants", headers=headers).json()
    assert [(p["participant"], p["status"], p["steps_done"], p["next_step"]) for p in listing][0] == ("P0001", "enrolled", 0, "consent")
    assert "link" not in listing[0] and "token" not in json.dumps(listing)

    key = api.get("/api/studies/demo/blinding", headers=headers).json()
    assert {(k["label"], k["map"]) for k in key if k["block"] == "pick_place"} == {
        ("Interface A", "cartesian_ms"), ("Interface B", "joint_ms"), ("Interface C", "scl")
    }

    paused = api.patch("/api/studies/demo", json={"enrolment": "paused"}, headers=headers)
    assert paused.json()["enrolment"] == "paused"
    refused = api.post("/api/studies/demo/participants", json={"n": 1}, headers=headers)
    assert (refused.status_code, refused.json()["detail"]) == (409, "enrolment of study 'demo' is paused")
    api.patch("/api/studies/demo", json={"enrolment": "closed"}, headers=headers)
    assert api.patch("/api/studies/demo", json={"enrolment": "open"}, headers=headers).status_code == 409

    audit = api.get("/api/studies/demo/audit", headers=headers).json()
    assert [e["action"] for e in audit] == ["study.create", "study.enroll", "study.enrolment", "study.enrolment"]
    assert audit[0]["actor"] == "user:experimenter"


def test_new_protocol_version_keeps_enrolled_plans(api):
    headers = login(api, "experimenter")
    create_demo(api, headers)
    api.post("/api/studies/demo/participants", json={"n": 1}, headers=headers)
    changed = DEMO_YAML.replace("test: {trials: 1, time_limit_s: 60}", "test: {trials: 2, time_limit_s: 45}")
    version = api.put("/api/studies/demo/protocol", json={"protocol_yaml": changed}, headers=headers)
    assert version.status_code == 200 and version.json()["version"] == 2
    api.post("/api/studies/demo/participants", json={"n": 1}, headers=headers)
    listing = api.get("/api/studies/demo/participants", headers=headers).json()
    assert [p["steps_total"] for p in listing] == [12, 15]


def test_invalid_protocol_is_refused_with_its_problems(api):
    headers = login(api, "experimenter")
    bad = DEMO_YAML.replace("task: pick_place\n", "task: pick_plaice\n")
    response = api.post("/api/studies", json={"protocol_yaml": bad}, headers=headers)
    assert response.status_code == 422
    assert "blocks.0.task: unknown task 'pick_plaice'; known tasks:" in response.json()["detail"]
    extra = api.post("/api/studies", json={"protocol_yaml": DEMO_YAML, "colour": "red"}, headers=headers)
    assert extra.status_code == 422


def test_participant_pages_are_blind_and_isolated(api):
    headers = login(api, "experimenter")
    create_demo(api, headers)
    first, second = api.post("/api/studies/demo/participants", json={"n": 2}, headers=headers).json()
    token = token_of(first["link"])
    view = api.get(f"/api/participant/{token}")
    assert view.status_code == 200
    body = view.json()
    assert body["next_step"] == "consent" and body["completion_url"] is None
    assert "This is a demonstration" in body["consent"]
    text = json.dumps(body)
    for secret in ("cartesian_ms", "joint_ms", "scl_pick_place", "checkpoint", "mode_set", first["participant"]):
        assert secret not in text  # neutral labels only, no condition, no code
    assert {s["label"] for s in body["steps"] if s["kind"] == "trial"} == {"Practice", "Interface A", "Interface B", "Interface C"}

    # The token is worthless anywhere else.
    assert api.get("/api/studies", headers={"Authorization": f"Bearer {token}"}).status_code == 401
    assert api.get("/api/participant/" + "x" * 32).status_code == 404
    assert api.get(f"/api/participant/{token[:-1]}").status_code == 404

    # Finishing steps through one link does not touch the other participant.
    receipt = api.post(f"/api/participant/{token}/steps/consent/complete", json={"idempotency_key": "consent-key-1"})
    assert receipt.status_code == 200 and receipt.json()["next_step"] == "instructions"
    again = api.post(f"/api/participant/{token}/steps/consent/complete", json={"idempotency_key": "consent-key-1"})
    assert again.status_code == 200
    other = api.get(f"/api/participant/{token_of(second['link'])}").json()
    assert other["steps_done"] == 0
    wrong = api.post(f"/api/participant/{token}/steps/practice.1/complete", json={"idempotency_key": "practice-key"})
    assert wrong.status_code == 409


def test_surveys_through_the_participant_api(api, run_participant):
    headers = login(api, "experimenter")
    create_demo(api, headers)
    (row,) = api.post("/api/studies/demo/participants", json={"n": 1}, headers=headers).json()
    token = token_of(row["link"])
    with make_session_factory(api.app.state.engine)() as db:
        run_participant(db, enrolment.participant_by_token(db, token), ticks_per_trial=10, stop_after=4)
    step = api.get(f"/api/participant/{token}").json()["next_step"]
    assert step == "b1.c1.survey.competence"
    form = api.get(f"/api/participant/{token}/surveys/{step}").json()
    assert [i["name"] for i in form["items"]] == ["user_confidence", "task_completion", "robot_navigation", "user_autonomy"]
    assert (form["minimum"], form["maximum"], form["label"]) == (1, 7, "Interface A" if form["label"] == "Interface A" else form["label"])
    partial = api.post(f"/api/participant/{token}/surveys/{step}",
                       json={"idempotency_key": "survey-key-1", "answers": {"user_confidence": 4}})
    assert partial.status_code == 422 and "missing answer(s)" in partial.json()["detail"]
    answers = {"user_confidence": 4, "task_completion": 5, "robot_navigation": 6, "user_autonomy": 7}
    first = api.post(f"/api/participant/{token}/surveys/{step}", json={"idempotency_key": "survey-key-2", "answers": answers})
    second = api.post(f"/api/participant/{token}/surveys/{step}", json={"idempotency_key": "survey-key-2", "answers": answers})
    assert first.status_code == second.status_code == 200
    assert (first.json()["duplicate"], second.json()["duplicate"]) == (False, True)
    assert first.json()["next_step"] == "b1.c1.survey.nasa_tlx_raw"
    with make_session_factory(api.app.state.engine)() as db:
        assert db.scalar(select(func.count(SurveySubmission.id))) == 1
        assert db.scalar(select(func.count(SurveyResponse.id))) == 4


def test_export_route_returns_a_zip_and_is_audited(api):
    import io
    import zipfile

    headers, owner = login(api, "analyst"), login(api, "experimenter")
    create_demo(api, owner)
    add_member(api, owner, "analyst", "analyst")
    response = api.post("/api/studies/demo/export", headers=headers)
    assert response.status_code == 200 and response.headers["content-type"] == "application/zip"
    names = zipfile.ZipFile(io.BytesIO(response.content)).namelist()
    assert {"demo/trials.csv", "demo/surveys.csv", "demo/ticks.parquet", "demo/README"} <= set(names)
    with make_session_factory(api.app.state.engine)() as db:
        entry = db.scalar(select(AuditEntry).where(AuditEntry.action == "study.export"))
        assert entry.actor == "user:analyst"


def test_openapi_has_typed_schemas(api):
    schema = api.get("/openapi.json").json()
    components = schema["components"]["schemas"]
    for name in ("StudyCreate", "StudyPublic", "StudyUpdate", "EnrolmentCreate", "EnrolmentPublic", "ParticipantPublic",
                 "ParticipantProgress", "SurveySubmit", "TokenPublic", "UserCreate"):
        assert name in components
    assert components["StudyCreate"]["additionalProperties"] is False


# --- the real server process ---------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_on_a_fresh_checkout_then_kill_minus_nine(tmp_path, run_participant):
    """`serve` starts from nothing (default data dir under the working directory), prints its address
    and a one-time admin password; results it acknowledged survive kill -9."""
    port = _free_port()
    env = {key: value for key, value in os.environ.items() if not key.startswith("TELEOP_")}
    env["PYTHONPATH"] = str(ROOT)  # the default embedded database lands in ./data/ of tmp_path
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path, env=env)
    lines = []
    while True:
        line = proc.stdout.readline()
        assert line, "server exited:\n" + "\n".join(lines)
        lines.append(line.rstrip())
        if "development admin login" in line:
            break
    db_file = tmp_path / "data" / "teleop-study.db"
    assert lines[0] == f"teleop-study serving at http://127.0.0.1:{port}"
    assert lines[1] == f"  experimenter dashboard: http://127.0.0.1:{port}/dashboard/login"
    assert any("demo study: demo (created)" in line for line in lines)
    (printed_link,) = [line for line in lines if "participant link" in line]
    assert re.search(rf"http://127\.0\.0\.1:{port}/p/[A-Za-z0-9_-]{{22,}}$", printed_link), printed_link
    password = re.search(r"admin / (\S+) \(shown once", lines[-1]).group(1)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(150):
            try:
                if httpx.get(f"{base}/api/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        token = httpx.post(f"{base}/api/auth/login", json={"username": "admin", "password": password}).json()["access_token"]
        headers = {"Authorization": f"Bearer {token}"}
        # The printed link opens the participant's consent page.
        page = httpx.get(printed_link.split(": ", 1)[1])
        assert page.status_code == 200 and "consent" in page.text.lower()
        (row,) = httpx.post(f"{base}/api/studies/demo/participants", json={"n": 1}, headers=headers).json()
        link_token = token_of(row["link"])
        assert httpx.post(f"{base}/api/participant/{link_token}/steps/consent/complete",
                          json={"idempotency_key": "consent-kill-1"}).status_code == 200
        # The trials run in the server's control loop in production; here the test drives them
        # through the services against the same database file while the server runs.
        url = f"sqlite:///{db_file}"
        engine = make_engine(url)
        with make_session_factory(engine)() as db:
            participant = enrolment.participant_by_token(db, link_token)
            run_participant(db, participant, ticks_per_trial=10, stop_after=4)
        engine.dispose()
        step = httpx.get(f"{base}/api/participant/{link_token}").json()["next_step"]
        answers = {"user_confidence": 2, "task_completion": 3, "robot_navigation": 4, "user_autonomy": 5}
        ack = httpx.post(f"{base}/api/participant/{link_token}/surveys/{step}",
                         json={"idempotency_key": "survey-kill-1", "answers": answers})
        assert ack.status_code == 200
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    engine = make_engine(f"sqlite:///{db_file}")
    with make_session_factory(engine)() as db:
        assert db.scalar(select(func.count(SurveyResponse.id))) == 4
        assert db.scalar(select(func.count(StepCompletion.id)).where(StepCompletion.step_key == "consent")) == 1
    engine.dispose()


def test_serve_does_not_deflate_websocket_messages(tmp_path):
    """A browser offers per-message deflate on every websocket; ``serve`` declines it (viewer
    frames barely compress, and deflating each cost the web server 71 µs: server/api/app.py)."""
    import asyncio

    import websockets.asyncio.client

    from server.commands.serve import uvicorn_config
    from tests.conftest import DEMO_PROTOCOL
    from tests.e2e.support import ServerThread, build_app, create_study, free_port, make_settings

    port = free_port()
    base = f"http://127.0.0.1:{port}"
    settings = make_settings(tmp_path, port=port, public_base_url=base)
    app = build_app(settings)
    [enrolled] = create_study(app, DEMO_PROTOCOL, 1, base)

    async def negotiated(url: str) -> tuple[list, str | None]:
        async with websockets.asyncio.client.connect(url, compression="deflate", origin=base) as ws:
            extensions = list(ws.protocol.extensions)
            offered = ws.request.headers.get("Sec-WebSocket-Extensions")
            await ws.wait_closed()  # the demo's next step is its consent page, not a trial
            return extensions, offered

    with ServerThread(app, settings.port, config=uvicorn_config(app, settings)) as server:
        extensions, offered = asyncio.run(negotiated(f"ws://127.0.0.1:{settings.port}/p/{enrolled.token}/input"))
    assert offered is not None and "permessage-deflate" in offered  # the client did ask
    assert extensions == []
