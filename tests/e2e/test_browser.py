"""End-to-end tests in headless Debian Chromium with a simulated gamepad.

One uvicorn server and one browser serve the whole module; each test uses its own participant.

WebGL here is SwiftShader (software) on a shared 2-core machine: drawing the scene starves the
page's main thread, so the page's animation frames and timers slow to a few per second. The tests
therefore never wait for frames: they check that the viewer connects and take a screenshot with the
scene, then hide the viewer (``display: none``) so that the input timing they check is the page's
own, not the software rasteriser's. Everything asserted about the robot is read on the server.

Screenshots go to ``$TELEOP_E2E_SCREENSHOTS`` when set, else to the test's temporary directory.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

from tests.e2e.support import (
    CHROMIUM,
    FAKE_GAMEPAD,
    ServerThread,
    answer_survey,
    build_app,
    complete_page_steps,
    create_study,
    drive_trial,
    free_port,
    make_settings,
    wait_until,
)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)"),
]

PROTOCOL = Path(__file__).with_name("protocol_e2e.yaml")
BUTTON_MODE, BUTTON_RESET, BUTTON_START = 0, 1, 9
HIDE_VIEWER = "#viewer { display: none !important; }"
#: Hides the viewer on every page loaded from now on (it still loads and connects, but never draws).
HIDE_VIEWER_SCRIPT = (
    "document.addEventListener('DOMContentLoaded', () => { const s = document.createElement('style');"
    f" s.id = 'hide-viewer'; s.textContent = {HIDE_VIEWER!r}; document.head.appendChild(s); }});"
)


@pytest.fixture(scope="module")
def shots(tmp_path_factory) -> Path:
    directory = Path(os.environ.get("TELEOP_E2E_SCREENSHOTS") or tmp_path_factory.mktemp("screenshots"))
    directory.mkdir(parents=True, exist_ok=True)
    return directory


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    settings = make_settings(tmp_path_factory.mktemp("e2e"))
    app = build_app(settings)
    with ServerThread(app, free_port()) as server:
        people = create_study(app, PROTOCOL, 6, server.url)
        yield app, server, people


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    context.add_init_script(FAKE_GAMEPAD)
    context.set_default_timeout(150_000)  # a shared, software-rendering machine is slow to navigate
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.errors = errors
    yield page
    context.close()
    assert [e for e in errors if "WebGL" not in e] == []


def link_of(server, person) -> str:
    return f"{server.url}/p/{person.token}"


def session_of(app, token):
    from server.services.enrolment import participant_by_token

    with app.state.session_factory() as db:
        participant_id = participant_by_token(db, token).id
    binding = wait_until(lambda: app.state.web.binding(participant_id), message="a live session")
    return binding.session


def until_js(page, expression: str, timeout_s: float = 10.0):
    """Poll a page expression from here (the pages' CSP forbids the string eval that Playwright's
    ``wait_for_function`` injects)."""
    from playwright.sync_api import Error

    def check() -> bool:
        try:
            return page.evaluate(f"() => Boolean({expression})")
        except Error:  # the page is navigating
            return False

    return wait_until(check, timeout_s=timeout_s, message=expression)


def press(page, button: int, hold_s: float = 0.25) -> None:
    page.evaluate(f"window.__pad.setButton({button}, true)")
    time.sleep(hold_s)
    page.evaluate(f"window.__pad.setButton({button}, false)")
    time.sleep(0.1)


def finish_early(page) -> None:
    """Start twice during a trial: "Finish early" asks for a second press."""
    press(page, BUTTON_START)
    press(page, BUTTON_START)


def test_consent_and_the_illustrated_controls_page(site, page, shots):
    app, server, people = site
    page.goto(link_of(server, people[0]))
    assert page.locator("h1").inner_text() == "Information and consent"
    page.screenshot(path=str(shots / "01_consent.png"), full_page=True)
    page.click("#consent-submit")  # not ticked: the browser refuses the form
    assert page.locator("h1").inner_text() == "Information and consent"
    page.check("#agree")
    page.click("#consent-submit")
    page.wait_for_selector("text=How to control the robot")
    assert page.locator("svg.gamepad").count() == 1
    # The live controller check follows the simulated gamepad.
    page.evaluate("window.__pad.setAxes(1, 0)")
    until_js(page, "document.getElementById('input-source').textContent.startsWith('gamepad')")
    until_js(page, "document.getElementById('stick-dot').style.transform.includes('40px')")
    press(page, BUTTON_RESET)
    until_js(page, "document.getElementById('input-button').textContent === 'reset'")
    page.evaluate("window.__pad.setAxes(0, 0)")
    page.screenshot(path=str(shots / "02_instructions.png"), full_page=True)
    page.click("#instructions-submit")
    page.wait_for_selector("#trial")
    assert "Practice · trial 1 of 1" in page.locator(".hud-heading").inner_text()


def test_a_trial_driven_by_the_gamepad(site, page, shots):
    """The arm moves because the gamepad pushed an axis; mode switch; reset; the watchdog."""
    app, server, people = site
    person = people[1]
    complete_page_steps(server.url, person.token)
    page.goto(link_of(server, person))
    session = session_of(app, person.token)
    wait_until(lambda: session.viewer_clients() > 0,
               timeout_s=90, message="the viewer to connect through the proxy")
    until_js(page, "!document.getElementById('intro-start').disabled", timeout_s=30)
    time.sleep(3)  # let the software rasteriser draw the scene once for the screenshot
    page.screenshot(path=str(shots / "03_trial_intro.png"), timeout=120_000)
    page.add_style_tag(content=HIDE_VIEWER)
    page.add_init_script(HIDE_VIEWER_SCRIPT)

    press(page, BUTTON_START)
    wait_until(lambda: session.snapshot().state == "running", message="the trial to start")
    until_js(page, "document.getElementById('overlay').hidden")

    # Stick up is -1 in the Gamepad API and forward (+1) for the loop: the arm moves.
    q0 = session.arm_q()
    page.evaluate("window.__pad.setAxes(0, -1)")
    wait_until(lambda: np.abs(session.arm_q() - q0).max() > 0.05, message="the arm to move")
    assert session.input.sample().axes == (0.0, 1.0)
    page.evaluate("window.__pad.setAxes(0, 0)")

    press(page, BUTTON_MODE)
    wait_until(lambda: session.snapshot().mode == 1, message="the mode to switch")
    until_js(page, "document.getElementById('mode-label').textContent === 'z-yaw'")
    assert page.locator("#mode-count").inner_text() == "(2 of 3)"

    press(page, BUTTON_RESET)
    wait_until(lambda: session.snapshot().resets == 1, message="the reset to be counted")
    home = session.scene_info().q_home
    wait_until(lambda: np.abs(session.arm_q() - home).max() < 0.02, message="the arm back at home")

    # The watchdog: the page stops sending (a stalled network), the arm stops within 200 ms.
    page.evaluate("window.__pad.setAxes(0.8, 0)")
    moving = session.arm_q()
    wait_until(lambda: np.abs(session.arm_q() - moving).max() > 0.02, message="the arm to move again")
    trips = session.counters()["watchdog_trips"]
    page.evaluate("() => { window.__send = WebSocket.prototype.send; WebSocket.prototype.send = function () {}; }")
    time.sleep(0.3)  # 100 ms to trip the watchdog, 200 ms to stop
    stopped = session.arm_q()
    time.sleep(0.3)
    assert np.abs(session.arm_q() - stopped).max() < 2e-3
    assert session.counters()["watchdog_trips"] == trips + 1
    until_js(page, "document.getElementById('input-status').textContent.includes('signal lost')")
    page.evaluate("() => { window.__pad.setAxes(0, 0); WebSocket.prototype.send = window.__send; }")
    assert session.snapshot().state == "running"

    page.screenshot(path=str(shots / "04_trial_running.png"))
    finish_early(page)
    until_js(page, "!document.getElementById('end-continue').disabled", timeout_s=20)
    assert page.locator("#end-title").inner_text() == "Trial finished"
    page.screenshot(path=str(shots / "05_trial_end.png"))
    # The next trial's page is checked for its HUD only: its scene viewer is not loaded, because
    # under load the software rasteriser can hold the navigation past any sensible timeout.
    page.route("**/viewer/**", lambda route: route.abort())
    page.click("#end-continue", no_wait_after=True)
    page.wait_for_selector("#trial .hud-heading >> text=/Interface [AB]/")
    assert re.search(r"Interface [AB] · trial 1 of 1", page.locator(".hud-heading").inner_text())


def test_the_surveys_with_sliders_pairs_and_radio_scales(site, page, shots):
    app, server, people = site
    person = people[2]
    complete_page_steps(server.url, person.token)
    drive_trial(server.url, person.token)
    drive_trial(server.url, person.token)
    page.goto(link_of(server, person))
    assert page.locator("h1").inner_text() == "Workload (NASA-TLX)"
    assert page.locator('input[type="range"]').count() == 6
    assert page.locator(".pair-item").count() == 15
    page.click("#survey-submit")  # nothing answered: the page flags every question and stays
    assert page.locator("fieldset.missing").count() == 21
    assert page.locator("h1").inner_text() == "Workload (NASA-TLX)"
    for i, slider in enumerate(page.locator('input[type="range"]').all()):
        slider.fill(str(5 * (3 + 2 * i)))
    for pair in page.locator(".pair-item").all():
        pair.locator('input[value="0"]').check()
    assert page.locator("fieldset.missing").count() == 0
    assert page.locator(".slider-item output").first.inner_text() == "15"
    page.screenshot(path=str(shots / "06_survey_tlx.png"), full_page=True)
    page.click("#survey-submit")
    page.wait_for_selector("text=Your experience with this interface")
    items = page.locator(".likert-item")
    assert items.count() == 10 and items.first.locator('input[type="radio"]').count() == 7
    for item in items.all():
        item.locator('input[value="5"]').check()
    page.screenshot(path=str(shots / "07_survey_likert.png"), full_page=True)
    page.click("#survey-submit")
    page.wait_for_selector("text=Perceived competence")
    for item in page.locator(".likert-item").all():
        item.locator('input[value="6"]').check()
    page.screenshot(path=str(shots / "08_survey_competence.png"), full_page=True)
    page.add_init_script(HIDE_VIEWER_SCRIPT)
    page.click("#survey-submit", no_wait_after=True)
    page.wait_for_selector("#trial")

    from sqlalchemy import select

    from server.storage.tables import SurveyResponse, SurveySubmission

    with app.state.session_factory() as db:
        rows = db.execute(select(SurveySubmission.instrument, SurveyResponse.item, SurveyResponse.score)
                          .join(SurveyResponse, SurveyResponse.submission_id == SurveySubmission.id)).all()
    scores = {(instrument, item): score for instrument, item, score in rows}
    assert scores[("nasa_tlx_weighted", "mental")] == 15.0
    assert scores[("nasa_tlx_weighted", "frustration")] == 65.0
    assert scores[("nasa_tlx_weighted", "pair:effort|frustration")] == 0.0
    assert scores[("likert", "accuracy")] == 5.0 and scores[("competence", "user_confidence")] == 6.0


def test_reloading_resumes_at_the_first_unfinished_step(site, page, shots):
    app, server, people = site
    person = people[3]
    complete_page_steps(server.url, person.token)
    # The viewer stays visible: Start is enabled only once it has drawn the scene.
    page.goto(link_of(server, person))
    session = session_of(app, person.token)
    until_js(page, "!document.getElementById('intro-start').disabled", timeout_s=90)
    page.click("#intro-start")
    wait_until(lambda: session.snapshot().state == "running", message="the trial to start")
    page.reload()  # a crash or an accidental reload in the middle of the trial
    until_js(page, "!document.getElementById('intro-start').disabled", timeout_s=90)
    assert "Practice · trial 1 of 1" in page.locator(".hud-heading").inner_text()

    from sqlalchemy import select

    from server.storage.tables import Trial

    def attempts():
        with app.state.session_factory() as db:
            return db.execute(select(Trial.attempt, Trial.status).order_by(Trial.id)
                              .where(Trial.step_key == "practice.1", Trial.participant_id == session_participant(app, person))).all()

    wait_until(lambda: attempts() == [(1, "interrupted")], message="the interrupted attempt to be stored")
    # Finish this trial from the page, then leave in the middle of the surveys.
    page.click("#intro-start")
    wait_until(lambda: session.snapshot().state == "running", message="attempt 2 to start")
    time.sleep(0.4)  # let the click's 150 ms button pulse end, so the next press is a new edge
    finish_early(page)
    until_js(page, "!document.getElementById('end-continue').disabled", timeout_s=20)
    assert attempts() == [(1, "interrupted"), (2, "completed")]
    drive_trial(server.url, person.token)
    answer_survey(server.url, person.token)
    page.goto(link_of(server, person))
    assert page.locator("h1").inner_text() == "Your experience with this interface"


def next_step(app, person):
    from server.services import runs
    from server.services.enrolment import participant_by_token

    with app.state.session_factory() as db:  # a fresh session: a long one would see old data
        return runs.progress(db, participant_by_token(db, person.token)).next_step


def session_participant(app, person) -> int:
    from server.services.enrolment import participant_by_token

    with app.state.session_factory() as db:
        return participant_by_token(db, person.token).id


def test_the_final_page_sends_the_participant_back_to_the_panel(site, page, shots):
    app, server, people = site
    person = people[4]
    complete_page_steps(server.url, person.token)
    for _ in range(3):  # the practice and both interfaces, each followed by its surveys
        drive_trial(server.url, person.token, seconds=0.1)
        while (step := next_step(app, person)) is not None and step.kind == "survey":
            answer_survey(server.url, person.token)
    assert next_step(app, person) is None
    page.goto(link_of(server, person))
    assert page.locator("h1").inner_text() == "Thank you!"
    assert page.locator("#completion-link").get_attribute("href") == "https://panel.example.org/complete?code=TEST123"
    page.screenshot(path=str(shots / "09_done.png"), full_page=True)


def test_the_experimenter_watches_and_aborts_a_live_trial(site, page, shots):
    from server.services import accounts, membership, studies

    app, server, people = site
    person = people[5]
    with app.state.session_factory() as db:
        accounts.create_user(db, username="erin", role="experimenter", password="correct horse battery", actor="test")
        membership.set_member(db, studies.get_study(db, 1), username="erin", role="experimenter", actor="test")
    complete_page_steps(server.url, person.token)
    participant_ws = drive_trial(server.url, person.token, seconds=0.2, finish=False)
    try:
        page.add_init_script(HIDE_VIEWER_SCRIPT)
        page.goto(f"{server.url}/dashboard/login")
        page.fill("#username", "erin")
        page.fill("#password", "correct horse battery")
        page.click("#login-submit")
        page.wait_for_selector("text=Live sessions")
        assert page.locator("#live tbody tr").count() >= 1
        page.screenshot(path=str(shots / "10_dashboard.png"), full_page=True)
        participant_id = session_participant(app, person)
        page.click(f"#live a[href='/dashboard/live/{participant_id}']")
        until_js(page, "document.querySelector('#status dd[data-key=state]').textContent === 'running'")
        assert page.locator("#status dd[data-key=map]").inner_text() == "cartesian_ms"
        assert page.locator("#input dd[data-key=axes]").inner_text() == "0.30, 0.60"
        session = session_of(app, person.token)
        page.click("#abort-button")
        until_js(page, "document.getElementById('control-result').textContent === 'abort: done'")
        wait_until(lambda: getattr(session.snapshot().last_end, "reason", None) == "aborted",
                   message="the trial to end as aborted")
        # The same scene, read-only: the observer's own viewer connection through the proxy.
        page.evaluate("() => document.getElementById('hide-viewer').remove()")
        wait_until(lambda: session.viewer_clients() >= 1, timeout_s=90, message="the observer's viewer")
        time.sleep(3)
        page.screenshot(path=str(shots / "11_live_view.png"), timeout=120_000)
    finally:
        participant_ws.close()
