"""The participant's pages and channels over HTTP and websockets (no browser): order, resume,
server-side survey validation, input validation, origin checks, and what is stored."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from starlette.websockets import WebSocketDisconnect

from server.live.input import encode_input
from server.protocols import get_instrument
from server.services import runs
from server.storage.tables import Event, Participant, StepCompletion, SurveyResponse, TickBatch, Trial
from tests.e2e.support import build_app, create_study, make_settings

PROTOCOL = Path(__file__).parent / "e2e" / "protocol_e2e.yaml"
ORIGIN = {"origin": "http://testserver"}


@pytest.fixture(scope="module")
def web(tmp_path_factory):
    settings = make_settings(tmp_path_factory.mktemp("web"))
    app = build_app(settings)
    with TestClient(app) as client:
        people = create_study(app, PROTOCOL, 8, "http://testserver")
        yield client, app, people


def key_of(html: str) -> str:
    return re.search(r'name="idempotency_key" value="([^"]+)"', html).group(1)


def heading(html: str) -> str:
    return re.search(r"<h1[^>]*>(.*?)</h1>", html, re.S).group(1).strip()


def pass_intro(client, token: str) -> None:
    page = client.get(f"/p/{token}").text
    client.post(f"/p/{token}/consent", data={"step": "consent", "idempotency_key": key_of(page), "agree": "yes"})
    page = client.get(f"/p/{token}").text
    client.post(f"/p/{token}/instructions", data={"step": "instructions", "idempotency_key": key_of(page)})


def participant_row(app, token: str) -> Participant:
    from server.services.enrolment import participant_by_token

    with app.state.session_factory() as db:
        return participant_by_token(db, token)


def status_until(ws, predicate, timeout_s: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message = ws.receive_json()
        if message["type"] == "status" and predicate(message["status"]):
            return message["status"]
    raise AssertionError("status never matched")


def run_trial(ws, *, seconds: float = 0.3) -> None:
    """Start, drive forward for ``seconds``, finish with the start button; wait until it is saved."""
    status_until(ws, lambda s: s["state"] == "ready")
    ws.send_text(encode_input(1, (0, 0), start=True))
    ws.send_text(encode_input(2, (0, 0)))
    status_until(ws, lambda s: s["state"] == "running")
    end = time.monotonic() + seconds
    seq = 3
    while time.monotonic() < end:
        ws.send_text(encode_input(seq, (0.0, 1.0)))
        seq += 1
        time.sleep(0.02)
    ws.send_text(encode_input(seq, (0, 0), start=True))
    status_until(ws, lambda s: s.get("last_end", {}).get("saved"))


# ---- access --------------------------------------------------------------------------------------


def test_an_unknown_token_reaches_nothing(web):
    client, _app, people = web
    bogus = "x" * 32
    for method, path in [("get", f"/p/{bogus}"), ("get", f"/p/{bogus}/viewer/"),
                         ("post", f"/p/{bogus}/consent"), ("post", f"/p/{bogus}/survey")]:
        response = getattr(client, method)(path, headers=ORIGIN)
        assert response.status_code == 404, path
        assert "This link is not valid" in response.text
    for path in (f"/p/{bogus}/input", f"/p/{bogus}/viewer"):
        with pytest.raises(WebSocketDisconnect) as closed:
            with client.websocket_connect(path, headers=ORIGIN):
                pass
        assert closed.value.code == 1008
    # A real token opens its own pages only.
    assert client.get(f"/p/{people[0].token}").status_code == 200


def test_participant_tokens_are_long_and_pages_carry_no_condition(web):
    client, _app, people = web
    token = people[1].token
    assert len(token) >= 22  # 128 bits in URL-safe base64 (the links carry 192)
    pass_intro(client, token)
    page = client.get(f"/p/{token}").text
    assert "Practice · trial 1 of 1" in page
    for secret in ("cartesian_ms", "joint_ms", "cartesian", "mode_set"):
        assert secret not in page
    assert "Content-Security-Policy" in client.get(f"/p/{token}").headers


def test_websockets_refuse_a_foreign_origin(web):
    client, _app, people = web
    token = people[2].token
    pass_intro(client, token)
    for origin in ({"origin": "https://evil.example"}, {}):
        with pytest.raises(WebSocketDisconnect) as closed:
            with client.websocket_connect(f"/p/{token}/input", headers=origin):
                pass
        assert closed.value.code == 1008
    response = client.post(f"/p/{token}/consent", data={"step": "consent"}, headers={"origin": "https://evil.example"})
    assert response.status_code == 403


# ---- page order and resume ---------------------------------------------------------------------


def test_consent_must_be_ticked_and_steps_cannot_be_skipped(web):
    client, app, people = web
    token = people[3].token
    page = client.get(f"/p/{token}").text
    assert heading(page) == "Information and consent"
    # Not ticked: the consent page again, with the reason.
    response = client.post(f"/p/{token}/consent", data={"step": "consent", "idempotency_key": key_of(page)})
    assert "Please tick the box" in response.text
    # Skipping ahead to the instructions does nothing.
    response = client.post(f"/p/{token}/instructions", data={"step": "instructions", "idempotency_key": "k" * 16})
    assert heading(response.text) == "Information and consent"
    # A double click on "Continue" stores one completion.
    key = key_of(page)
    for _ in range(2):
        client.post(f"/p/{token}/consent", data={"step": "consent", "idempotency_key": key, "agree": "yes"})
    participant = participant_row(app, token)
    with app.state.session_factory() as db:
        keys = db.scalars(select(StepCompletion.step_key).where(StepCompletion.participant_id == participant.id)).all()
    assert keys == ["consent"]
    assert heading(client.get(f"/p/{token}").text) == "How to control the robot"


def test_a_trial_over_the_input_channel_is_stored_and_cannot_be_redone(web):
    client, app, people = web
    token = people[4].token
    pass_intro(client, token)
    with client.websocket_connect(f"/p/{token}/input", headers=ORIGIN) as ws:
        run_trial(ws, seconds=0.4)
    participant = participant_row(app, token)
    with app.state.session_factory() as db:
        trial = db.scalars(select(Trial).where(Trial.participant_id == participant.id)).one()
        assert (trial.step_key, trial.status, trial.end_reason, trial.attempt) == ("practice.1", "completed", "participant", 1)
        kinds = db.scalars(select(Event.kind).where(Event.trial_id == trial.id).order_by(Event.seq)).all()
        assert kinds[0] == "trial_start" and kinds[-1] == "trial_end"
        ticks = sum(db.scalars(select(TickBatch.n_ticks).where(TickBatch.trial_id == trial.id)))
        assert ticks == pytest.approx(trial.duration_s * 100, abs=2)
    # The practice is done: the link now opens the next trial, and the practice cannot run again.
    assert "Interface A · trial 1 of 1" in client.get(f"/p/{token}").text
    binding = app.state.web.binding(participant.id)
    with client.websocket_connect(f"/p/{token}/input", headers=ORIGIN) as ws:
        status = status_until(ws, lambda s: s["state"] == "ready")
        assert status["key"] == "b1.c1.test.1" and status["label"] == "Interface A"
    assert binding.session.spec.key == "b1.c1.test.1"


def test_a_closed_tab_interrupts_the_trial_which_is_kept_and_repeated(web):
    client, app, people = web
    token = people[5].token
    pass_intro(client, token)
    with client.websocket_connect(f"/p/{token}/input", headers=ORIGIN) as ws:
        status_until(ws, lambda s: s["state"] == "ready")
        ws.send_text(encode_input(1, (0, 0), start=True))
        ws.send_text(encode_input(2, (0.5, 0.5)))
        status_until(ws, lambda s: s["state"] == "running")
    # The tab closed mid-trial. Reopening the link returns to the same step, a new attempt.
    participant = participant_row(app, token)

    def attempts():
        with app.state.session_factory() as db:
            return db.execute(
                select(Trial.attempt, Trial.status).where(Trial.participant_id == participant.id).order_by(Trial.id)
            ).all()

    deadline = time.monotonic() + 10
    while attempts() != [(1, "interrupted")]:
        assert time.monotonic() < deadline, attempts()
        time.sleep(0.05)
    assert "Practice · trial 1 of 1" in client.get(f"/p/{token}").text
    with client.websocket_connect(f"/p/{token}/input", headers=ORIGIN) as ws:
        run_trial(ws)
    assert attempts() == [(1, "interrupted"), (2, "completed")]
    with app.state.session_factory() as db:
        assert runs.progress(db, participant).done == ["consent", "instructions", "practice.1"]
        first = db.scalar(select(Trial).where(Trial.participant_id == participant.id, Trial.attempt == 1))
        # Why and when it stopped are kept: the closed page, at the trial time it had reached.
        assert first.end_reason == "disconnect" and 0 < first.duration_s < 10


def test_malformed_input_is_answered_with_the_reason_and_floods_are_dropped(web):
    client, app, people = web
    token = people[6].token
    pass_intro(client, token)
    with client.websocket_connect(f"/p/{token}/input", headers=ORIGIN) as ws:
        status_until(ws, lambda s: s["state"] == "ready")
        ws.send_text('{"seq": 1, "axes": [NaN, 0], "trigger": 0}')
        reply = ws.receive_json()
        while reply["type"] != "rejected":
            reply = ws.receive_json()
        assert reply["reason"] == "invalid input message: axes.0: Input should be a finite number"
        ws.send_text(json.dumps({"seq": 2, "axes": [0, 0], "trigger": 0, "pad": "x" * 600}))
        reply = ws.receive_json()
        while reply["type"] != "rejected":
            reply = ws.receive_json()
        assert reply["reason"].startswith("input message is ") and "the limit is 512" in reply["reason"]
        session = app.state.web.binding(participant_row(app, token).id).session
        before = session.input.messages
        started = time.monotonic()
        for seq in range(300):  # far beyond 120 per second
            ws.send_text(encode_input(10 + seq, (0, 0)))
        time.sleep(0.3)
        accepted = session.input.messages - before
        elapsed = time.monotonic() - started
        assert accepted <= 40 + 120 * elapsed + 1
        assert accepted >= 30


# ---- surveys -----------------------------------------------------------------------------------


def reach_first_survey(client, token: str) -> None:
    pass_intro(client, token)
    for _ in range(2):  # the practice and the first interface's trial
        with client.websocket_connect(f"/p/{token}/input", headers=ORIGIN) as ws:
            run_trial(ws, seconds=0.1)


def test_surveys_are_validated_on_the_server_and_all_three_kinds_are_stored(web):
    client, app, people = web
    token = people[7].token
    reach_first_survey(client, token)
    page = client.get(f"/p/{token}").text
    assert heading(page) == "Workload (NASA-TLX)"
    assert page.count('type="range" min="0" max="100" step="5"') == 6
    assert page.count('type="radio"') == 30  # 15 pairs, two choices each
    tlx = get_instrument("nasa_tlx_weighted")
    # Nothing answered: the form again, 422, every item flagged.
    response = client.post(f"/p/{token}/survey", data={"step": "b1.c1.survey.nasa_tlx_weighted", "idempotency_key": key_of(page)})
    assert response.status_code == 422
    assert "21 question(s) are not answered yet" in response.text
    # Off the 5-point grid: refused with the instrument's message.
    answers = {name: "50" for name in tlx.item_names if not name.startswith("pair:")}
    answers.update({name: "1" for name in tlx.item_names if name.startswith("pair:")})
    answers["mental"] = "52"
    response = client.post(f"/p/{token}/survey", data={"step": "b1.c1.survey.nasa_tlx_weighted",
                                                       "idempotency_key": key_of(page), **answers})
    assert response.status_code == 422
    assert "answer to &#39;mental&#39; must be one of 0..100 in steps of 5, got 52" in response.text
    answers["mental"] = "55"
    response = client.post(f"/p/{token}/survey", data={"step": "b1.c1.survey.nasa_tlx_weighted",
                                                       "idempotency_key": key_of(page), **answers})
    assert heading(response.text) == "Your experience with this interface"
    likert = get_instrument("likert")
    page = response.text
    assert page.count('type="radio"') == 7 * len(likert.items)
    response = client.post(f"/p/{token}/survey", data={
        "step": "b1.c1.survey.likert", "idempotency_key": key_of(page),
        **{name: "8" for name in likert.item_names}})
    assert response.status_code == 422 and "must be one of 1..7" in response.text
    response = client.post(f"/p/{token}/survey", data={
        "step": "b1.c1.survey.likert", "idempotency_key": key_of(page), **{name: "6" for name in likert.item_names}})
    assert heading(response.text) == "Perceived competence"
    page = response.text
    response = client.post(f"/p/{token}/survey", data={
        "step": "b1.c1.survey.competence", "idempotency_key": key_of(page),
        **{name: "4" for name in get_instrument("competence").item_names}})
    participant = participant_row(app, token)
    with app.state.session_factory() as db:
        second = runs.progress(db, participant).next_step
    assert second.key == "b1.c2.test.1"
    assert f"{second.label} · trial 1 of 1" in response.text
    with app.state.session_factory() as db:
        scores = dict(db.execute(select(SurveyResponse.item, SurveyResponse.score)).all())
        assert scores["mental"] == 55.0 and scores["pair:mental|physical"] == 1.0
        assert scores["naturalness"] == 6.0 and scores["user_autonomy"] == 4.0
        assert len(runs.progress(db, participant).done) == 7


def test_the_participant_routes_are_not_in_the_openapi_schema(web):
    client, _app, _people = web
    paths = client.get("/openapi.json").json()["paths"]
    assert not any(path.startswith(("/p/", "/dashboard", "/static/web")) for path in paths)


def test_two_participants_whose_sessions_share_a_process_keep_their_own_trials(tmp_path):
    settings = make_settings(tmp_path, live_sessions_per_process=2)
    app = build_app(settings)
    with TestClient(app) as client:
        people = create_study(app, PROTOCOL, 2, "http://testserver")
        app.state.live.hosts.spread = 1  # fill one process before starting another (this machine's cores)
        for person in people:
            pass_intro(client, person.token)
        first, second = people
        with client.websocket_connect(f"/p/{first.token}/input", headers=ORIGIN) as ws_a, \
                client.websocket_connect(f"/p/{second.token}/input", headers=ORIGIN) as ws_b:
            for ws in (ws_a, ws_b):
                status_until(ws, lambda s: s["state"] == "ready", timeout_s=60)
            ids = [participant_row(app, p.token).id for p in people]
            sessions = [app.state.web.binding(i).session for i in ids]
            assert sessions[0] is not sessions[1] and sessions[0].pid == sessions[1].pid
            for ws in (ws_a, ws_b):
                ws.send_text(encode_input(1, (0, 0), start=True))
                ws.send_text(encode_input(2, (0, 0)))
                status_until(ws, lambda s: s["state"] == "running")
            # Both run at once; the first ends after about 0.5 s, the second after about 1.6 s.
            started, seq, first_open = time.monotonic(), 3, True
            while time.monotonic() - started < 1.6:
                if first_open and time.monotonic() - started > 0.5:
                    ws_a.send_text(encode_input(seq, (0, 0), start=True))
                    status_until(ws_a, lambda s: s.get("last_end", {}).get("saved"))
                    first_open = False
                if first_open:
                    ws_a.send_text(encode_input(seq, (0.0, 1.0)))
                ws_b.send_text(encode_input(seq, (0.0, -1.0)))
                seq += 1
                time.sleep(0.02)
            ws_b.send_text(encode_input(seq, (0, 0), start=True))
            status_until(ws_b, lambda s: s.get("last_end", {}).get("saved"))
    with app.state.session_factory() as db:
        durations = []
        for participant_id in ids:
            trial = db.scalars(select(Trial).where(Trial.participant_id == participant_id)).one()
            assert (trial.step_key, trial.status, trial.end_reason) == ("practice.1", "completed", "participant")
            ticks = sum(db.scalars(select(TickBatch.n_ticks).where(TickBatch.trial_id == trial.id)))
            assert ticks == pytest.approx(trial.duration_s * 100, abs=2)  # its own ticks, every one
            durations.append(trial.duration_s)
        assert durations[1] - durations[0] > 0.6
