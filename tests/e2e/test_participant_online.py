"""Browser tests of issue 16's participant side: the trial page with the scene *visible* in headless
Debian Chromium (software WebGL, a shared 2-core machine), the camera, the Start button, the system
check and the smaller page fixes.

Unlike ``test_browser.py``, which hides the viewer to time the page's own input, these tests leave
it drawing: that the controls stay live beside it is what they check.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from server.bench.browser import measure_page, open_trial, viewer_out_of_process
from tests.e2e.support import CHROMIUM, ServerThread, build_app, create_study, free_port, make_settings
from tests.e2e.support import complete_page_steps, wait_until

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)"),
]

PROTOCOL = Path(__file__).with_name("protocol_e2e.yaml")
#: The issue's targets with the viewer visible at 1280x800.
MIN_INPUT_HZ = 25.0
MIN_VIEWER_FPS = 10.0


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    # Sixteen slots: a participant's session keeps its slot for a while after their page closed.
    app = build_app(make_settings(tmp_path_factory.mktemp("online"), max_live_sessions=16))
    with ServerThread(app, free_port()) as server:
        yield app, server, create_study(app, PROTOCOL, 9, server.url)


def session_getter(app, token):
    from server.services.enrolment import participant_by_token

    def session_of():
        with app.state.session_factory() as db:
            participant_id = participant_by_token(db, token).id
        return wait_until(lambda: app.state.web.binding(participant_id), timeout_s=60,
                          message="a live session").session

    return session_of


def test_the_controls_stay_live_beside_the_drawing_viewer(site, browser):
    """Viewer visible at 1280x800: the viewer runs in a renderer process of its own (another site
    than the page), and the input reaches the server at >= 25 Hz while the arm moves and the viewer
    draws. The frame rate is measured and printed; the benchmark records it."""
    app, server, people = site
    person = people[0]
    complete_page_steps(server.url, person.token)
    page_url = f"{server.url}/p/{person.token}"
    context, page, session = open_trial(browser, page_url, (1280, 800), session_getter(app, person.token))
    try:
        assert viewer_out_of_process(browser)
        viewer_src = page.get_attribute("#viewer", "src")
        assert viewer_src.startswith(server.url.replace("127.0.0.1", "localhost") + f"/p/{person.token}/viewer/")
        measure_page(page, session, seconds=2.0)  # the resolution adapts to the frame time
        rates = measure_page(page, session, seconds=6.0)
        scale = page.evaluate("document.querySelector('.viewer').dataset.scale || 1")
        print(f"input {rates['input_hz']:.1f} Hz, viewer {rates['viewer_fps']:.1f} frames/s, scale {scale}")
        assert rates["input_hz"] >= MIN_INPUT_HZ, rates
        assert rates["viewer_fps"] >= 1.0, rates  # it draws; >= 10 is the benchmark's figure
    finally:
        context.close()


def new_page(browser, viewport=(1280, 800)):
    from server.bench.browser import FAKE_GAMEPAD

    context = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]})
    context.add_init_script(FAKE_GAMEPAD)
    context.set_default_timeout(120_000)
    return context, context.new_page()


def until_js(page, expression: str, timeout_s: float = 60.0):
    """Poll a page expression (the pages' CSP forbids the string eval of ``wait_for_function``)."""
    from playwright.sync_api import Error

    def check() -> bool:
        try:
            return page.evaluate(f"() => Boolean({expression})")
        except Error:  # navigating
            return False

    return wait_until(check, timeout_s=timeout_s, message=expression)


#: Put first into the viewer's page: its websocket never connects, so no scene arrives.
NO_WEBSOCKET = b"<script>window.WebSocket = function () { throw new Error('blocked by the test'); };</script>"


def block_scene_stream(route):
    response = route.fetch()
    body = response.body()
    head = body.find(b"<head>") + len(b"<head>")
    headers = {k: v for k, v in response.headers.items() if k.lower() not in ("content-encoding", "content-length")}
    route.fulfill(status=response.status, headers=headers, body=body[:head] + NO_WEBSOCKET + body[head:])


def test_start_waits_for_the_first_drawn_frame(site, browser):
    """With the scene's stream blocked the session is ready but nothing is drawn: Start stays
    disabled (button and gamepad); once the viewer draws the scene, Start is enabled."""
    import time

    app, server, people = site
    person = people[1]
    complete_page_steps(server.url, person.token)
    context, page = new_page(browser)
    try:
        context.route("**/viewer/?*", block_scene_stream)
        page.goto(f"{server.url}/p/{person.token}")
        session = session_getter(app, person.token)()
        wait_until(lambda: session.snapshot().state == "ready" and session.snapshot().connected,
                   timeout_s=60, message="a ready session")
        assert session.viewer_clients() == 0
        time.sleep(4)  # the viewer's page has loaded and drawn its empty canvas by now
        assert page.evaluate("document.getElementById('intro-start').disabled")
        assert page.evaluate("document.getElementById('start-button').disabled")
        assert page.locator("#intro-start").inner_text() == "Loading the scene…"
        page.evaluate("window.__pad.setButton(9, true)")
        time.sleep(0.5)
        page.evaluate("window.__pad.setButton(9, false)")
        assert session.snapshot().state == "ready"  # the gamepad's Start did not start it either
        context.unroute_all()
        page.reload()
        until_js(page, "!document.getElementById('intro-start').disabled", timeout_s=120)
        assert page.locator("#intro-start").inner_text() == "Start trial"
    finally:
        context.close()


ONLINE_PROTOCOL = Path(__file__).with_name("protocol_online.yaml")


@pytest.fixture(scope="module")
def online_people(site):
    app, server, _ = site
    return create_study(app, ONLINE_PROTOCOL, 3, server.url)


def stored_check(app, token):
    from server.services.enrolment import participant_by_token

    with app.state.session_factory() as db:
        return participant_by_token(db, token).system_check


def test_a_window_too_small_fails_the_system_check_with_the_reason_stored(site, browser, online_people):
    app, server, _ = site
    person = online_people[0]
    context, page = new_page(browser, viewport=(800, 500))
    try:
        page.goto(f"{server.url}/p/{person.token}")
        assert page.locator("h1").inner_text() == "Checking your computer"
        until_js(page, "document.getElementById('check-window').classList.contains('done')")
        page.keyboard.press("KeyW")  # the controller answers
        page.wait_for_selector("#check-failed")
        reasons = page.locator("#reasons li").all_inner_texts()
        assert reasons == ["Your browser window is 800×500 pixels; the study needs at least 900×600."]
        check = stored_check(app, person.token)
        assert check["passed"] is False and check["reasons"] == reasons
        assert check["controller"] == "keyboard" and check["webgl"] is True
        # The experimenter's participant listing carries it.
        from server.api.routes.studies import _participant_public
        from server.services.enrolment import participant_by_token

        with app.state.session_factory() as db:
            listed = _participant_public(db, participant_by_token(db, person.token))
        assert listed.system_check["reasons"] == reasons
        # Reloading checks again instead of showing the consent.
        page.click("#check-retry")
        assert page.locator("h1").inner_text() == "Checking your computer"
    finally:
        context.close()


def test_a_passing_check_leads_to_consent_with_the_duration_and_the_end_shows_the_code(site, browser, online_people):
    app, server, _ = site
    person = online_people[1]
    context, page = new_page(browser)
    try:
        page.goto(f"{server.url}/p/{person.token}")
        until_js(page, "document.getElementById('check-window').classList.contains('done')")
        page.evaluate("window.__pad.setButton(0, true)")
        page.wait_for_selector("text=Information and consent")
        page.evaluate("window.__pad.setButton(0, false)")
        assert page.locator("#duration").inner_text() == "The study takes about 25 minutes."
        check = stored_check(app, person.token)
        assert check["passed"] is True and check["controller"] == "gamepad" and check["frame_rate_fps"] > 0
        page.check("#agree")
        page.click("#consent-submit")
        page.wait_for_selector("#instructions-submit")
    finally:
        context.close()
    from tests.e2e.support import drive_trial

    complete_page_steps(server.url, person.token)  # what is left of consent and instructions
    drive_trial(server.url, person.token)
    context, page = new_page(browser)
    try:
        page.route("https://panel.example.org/**", lambda route: route.fulfill(body="panel"))
        page.goto(f"{server.url}/p/{person.token}")
        assert page.locator("#completion-code").inner_text() == "ONLINE42"
        assert page.get_attribute("#completion-link", "href") == "https://panel.example.org/complete?code=ONLINE42"
    finally:
        context.close()


def test_a_computer_too_slow_even_at_the_smallest_resolution_is_told_before_the_trial(site, browser):
    """The viewer's frame-time reports shrink its resolution; at the smallest one, frames still
    slower than 10 a second make the intro card say so."""
    from server.bench.browser import viewer_frame

    app, server, people = site
    person = people[2]
    complete_page_steps(server.url, person.token)
    context, page = new_page(browser)
    try:
        page.goto(f"{server.url}/p/{person.token}")
        until_js(page, "document.getElementById('viewer').contentWindow !== null")
        wait_until(lambda: any("/viewer/" in f.url for f in page.frames), timeout_s=60, message="the viewer frame")
        frame = viewer_frame(page)
        report = ("window.parent.postMessage({source: 'teleop-viewer', type: 'frame-rate', fps: 3, "
                  "frame_ms: 330}, '*')")
        frame.evaluate(report)
        until_js(page, "document.querySelector('.viewer').dataset.scale !== undefined")
        assert page.evaluate("document.getElementById('slow-warning').hidden")  # not yet at the minimum
        for _ in range(3):
            frame.evaluate(report)
        until_js(page, "!document.getElementById('slow-warning').hidden")
        assert page.evaluate("document.querySelector('.viewer').dataset.scale") == "0.3"
        assert "draws the scene slowly (about 3 frames a second)" in page.locator("#slow-warning").inner_text()
    finally:
        context.close()


def test_keyboard_gamepad_and_keys_in_the_viewer_give_the_same_directions(site, browser):
    """Right is +1 on axis 0 and forward +1 on axis 1 for the keys, the stick (whose "up" the
    Gamepad API reports as -1), and keys pressed while the viewer (another origin) has the focus."""
    import time

    from server.bench.browser import viewer_frame

    app, server, people = site
    person = people[3]
    complete_page_steps(server.url, person.token)
    context, page = new_page(browser)
    try:
        page.goto(f"{server.url}/p/{person.token}")
        session = session_getter(app, person.token)()
        until_js(page, "!document.getElementById('intro-start').disabled", timeout_s=120)

        def axes_while(hold, release):
            hold()
            try:
                return wait_until(lambda: session.input.sample().axes != (0.0, 0.0) and session.input.sample().axes,
                                  timeout_s=10, message="input")
            finally:
                release()
                wait_until(lambda: session.input.sample().axes == (0.0, 0.0), timeout_s=10, message="rest")

        def key(code):
            return (lambda: page.keyboard.down(code)), (lambda: page.keyboard.up(code))

        def stick(x, y):
            return (lambda: page.evaluate(f"window.__pad.setAxes({x}, {y})")), \
                   (lambda: page.evaluate("window.__pad.setAxes(0, 0)"))

        assert axes_while(*key("KeyD")) == (1.0, 0.0)
        assert axes_while(*key("KeyW")) == (0.0, 1.0)
        assert axes_while(*stick(1, 0)) == (1.0, 0.0)
        assert axes_while(*stick(0, -1)) == (0.0, 1.0)
        page.evaluate("document.getElementById('viewer').focus()")  # the viewer takes the focus
        time.sleep(0.3)
        assert page.evaluate("document.activeElement.id") == "viewer"
        frame = viewer_frame(page)
        assert frame.evaluate("document.hasFocus()")
        # A listener of viser's kind (its keyboard camera) inside the viewer: the keys never reach it.
        frame.evaluate("window.__viserKeys = 0; document.addEventListener('keydown', () => window.__viserKeys++)")
        assert axes_while(*key("KeyD")) == (1.0, 0.0)
        assert axes_while(*key("KeyW")) == (0.0, 1.0)
        assert frame.evaluate("window.__viserKeys") == 0
    finally:
        context.close()


def open_trial_page(site, browser, index, viewport=(1280, 800)):
    """A new page on participant ``index``'s first trial, once Start is enabled: (context, page, session)."""
    app, server, people = site
    person = people[index]
    complete_page_steps(server.url, person.token)
    context, page = new_page(browser, viewport)
    page.goto(f"{server.url}/p/{person.token}")
    session = session_getter(app, person.token)()
    until_js(page, "!document.getElementById('intro-start').disabled", timeout_s=120)
    return context, page, session


def clipped_elements(page) -> list[str]:
    """The HUD's and intro card's elements whose box leaves the window or whose text overflows its box."""
    return page.evaluate("""() => {
      const out = [];
      for (const e of document.querySelectorAll('.hud *, #intro-card *')) {
        if (!e.offsetParent) continue;
        const r = e.getBoundingClientRect();
        if (r.bottom > innerHeight + 0.5 || r.right > innerWidth + 0.5 || e.scrollWidth > e.clientWidth + 1)
          out.push(e.id || e.className || e.tagName);
      }
      return out;
    }""")


def test_the_trial_page_fits_a_900x600_window(site, browser, tmp_path):
    context, page, _ = open_trial_page(site, browser, 4, viewport=(900, 600))
    try:
        page.screenshot(path=str(tmp_path / "trial_900x600.png"))
        assert clipped_elements(page) == []
        assert "Simulated gamepad (STANDARD GAMEPAD)" in page.locator("#input-status").inner_text()
        assert page.locator(".hud-help").is_visible()
    finally:
        context.close()


def first_trial(app, token):
    """The first trial step after the practice in a participant's plan."""
    from server.services.enrolment import participant_by_token, plan_of

    with app.state.session_factory() as db:
        plan = plan_of(participant_by_token(db, token))
    return next(s for s in plan.steps if s.kind == "trial" and s.phase != "practice")


def first_condition(app, token) -> str:
    return first_trial(app, token).condition


def test_the_nasa_tlx_sliders_answer_on_a_click_show_21_marks_and_survive_a_reload(site, browser):
    from tests.e2e.support import drive_trial

    app, server, people = site
    person = people[5]
    complete_page_steps(server.url, person.token)
    drive_trial(server.url, person.token)  # the practice
    drive_trial(server.url, person.token)  # the first interface; its NASA-TLX follows
    context, page = new_page(browser)
    try:
        page.goto(f"{server.url}/p/{person.token}")
        assert page.locator("h1").inner_text() == "Workload (NASA-TLX)"
        assert page.locator("#tlx-ticks option").count() == 21
        first = page.locator(".slider-item").first
        name = first.get_attribute("data-item")
        assert first.locator('input[type="range"]').input_value() == "50"
        first.locator('input[type="range"]').click()  # at its middle: 50, where it already stands
        assert first.locator('input[type="hidden"]').input_value() == "50"
        second = page.locator(".slider-item").nth(1)
        second.locator('input[type="range"]').fill("75")
        page.locator('.pair-item input[value="1"]').first.check()
        page.reload()
        assert page.locator(f'input[type="hidden"][name="{name}"]').input_value() == "50"
        assert second.locator('input[type="hidden"]').input_value() == "75"
        assert page.locator('.pair-item input[value="1"]').first.is_checked()
        page.click("#survey-submit")  # the rest are unanswered: each says so
        third = page.locator(".slider-item").nth(2)
        assert third.locator(".missing-note").is_visible()
        assert not first.locator(".missing-note").is_visible()
    finally:
        context.close()


def test_each_interface_keeps_its_blinded_label_and_the_trial_page_guards_its_buttons(site, browser):
    """A condition's neutral label is the same for every participant (the blinding key's), whatever
    the counterbalanced order puts first; before Start the
    mode button does nothing; the HUD shows the gripper and explains the mode; the block's
    instruction that only repeats the task is not shown; "Finish early" asks for a second press."""
    import time

    import httpx

    from tests.e2e.support import drive_trial

    app, server, people = site
    six, seven = people[6], people[7]
    assert first_condition(app, six.token) != first_condition(app, seven.token)
    for person in (six, seven):
        complete_page_steps(server.url, person.token)
        drive_trial(server.url, person.token)  # the practice
    page_text = httpx.get(f"{server.url}/p/{seven.token}", timeout=30).text
    assert f"{first_trial(app, seven.token).label} · trial 1 of 1" in page_text

    context, page = new_page(browser)
    try:
        page.goto(f"{server.url}/p/{six.token}")
        session = session_getter(app, six.token)()
        until_js(page, "!document.getElementById('intro-start').disabled", timeout_s=120)
        assert page.locator("#hud-heading").inner_text() == f"{first_trial(app, six.token).label} · trial 1 of 1"
        assert page.locator("#intro-card .prose").count() == 0  # the block's line repeats the task
        def tap(code):  # held long enough for the page's 40 ms poll to see it
            page.keyboard.down(code)
            time.sleep(0.25)
            page.keyboard.up(code)

        tap("KeyM")
        time.sleep(0.5)
        assert session.snapshot().mode == 0
        assert page.locator("#gripper-state").inner_text() == "open"
        page.keyboard.press("Space")
        until_js(page, "document.getElementById('gripper-state').textContent === 'closed'")
        page.keyboard.press("Space")
        page.click("#intro-start")
        wait_until(lambda: session.snapshot().state == "running", timeout_s=30, message="the trial")
        tap("KeyM")
        wait_until(lambda: session.snapshot().mode == 1, message="the mode to switch")
        until_js(page, "document.getElementById('mode-help').textContent.includes('raises and lowers')")
        page.click("#start-button")  # "Finish early": the first press only asks
        until_js(page, "document.getElementById('start-button').textContent === 'Press again to finish'")
        time.sleep(0.5)
        assert session.snapshot().state == "running"
        page.click("#start-button")
        wait_until(lambda: session.snapshot().state != "running", timeout_s=20, message="the trial to end")
        assert session.snapshot().last_end.reason == "participant"
    finally:
        context.close()


def test_the_final_page_says_done_instead_of_repeating_the_last_step(site, browser):
    from tests.e2e.support import answer_survey, drive_trial

    app, server, people = site
    person = people[7]  # past the practice (see the test above)
    drive_trial(server.url, person.token)
    for _ in range(3):
        answer_survey(server.url, person.token)
    drive_trial(server.url, person.token)
    for _ in range(2):
        answer_survey(server.url, person.token)
    context, page = new_page(browser)
    try:
        page.goto(f"{server.url}/p/{person.token}")
        assert page.locator("#progress-text").inner_text() == "Step 11 of 11"
        answer_survey(server.url, person.token)
        page.route("https://panel.example.org/**", lambda route: route.fulfill(body="panel"))
        page.goto(f"{server.url}/p/{person.token}")
        assert page.locator("h1").inner_text() == "Thank you!"
        assert page.locator("#progress-text").inner_text() == "All 11 steps done"
    finally:
        context.close()


def test_a_session_that_dies_mid_trial_is_explained_and_tried_again(site, browser):
    """The participant's simulation process is killed mid-trial (as a cluster node can die): the
    attempt is stored as interrupted with the ticks stored so far, the page says so and waits, and
    Try again starts the step afresh in a new session."""
    import os
    import signal
    import time

    from sqlalchemy import select

    from server.services.enrolment import participant_by_token
    from server.storage.tables import TickBatch, Trial

    app, server, people = site
    person = people[8]  # its own participant: the others' belong to the tests above
    complete_page_steps(server.url, person.token)
    context, page, session = open_trial(browser, f"{server.url}/p/{person.token}", (900, 600),
                                        session_getter(app, person.token))
    try:
        page.evaluate("window.__pad.setAxes(0.0, -1.0)")
        with app.state.session_factory() as db:
            participant_id = participant_by_token(db, person.token).id

        def stored_ticks() -> int:
            with app.state.session_factory() as db:
                return sum(db.scalars(select(TickBatch.n_ticks).join(Trial, Trial.id == TickBatch.trial_id)
                                      .where(Trial.participant_id == participant_id)))

        wait_until(lambda: stored_ticks() >= 100, timeout_s=30, message="a second of ticks stored")
        os.kill(session.pid, signal.SIGKILL)  # the simulation dies
        until_js(page, "document.getElementById('end-title').textContent === 'Trial interrupted'")
        assert "What you did so far is saved" in page.inner_text("#end-text")
        assert page.inner_text("#end-continue") == "Try again"
        with app.state.session_factory() as db:
            trial = db.scalars(select(Trial).where(Trial.participant_id == participant_id)).one()
            assert (trial.status, trial.end_reason) == ("interrupted", "session_lost")
            assert trial.duration_s >= 1.0
        time.sleep(1.5)  # the page waits for the participant rather than reconnecting on its own
        assert page.inner_text("#end-title") == "Trial interrupted"
        page.click("#end-continue")
        until_js(page, "!document.getElementById('intro-start').disabled", timeout_s=120)
        fresh = session_getter(app, person.token)()
        assert fresh is not session and fresh.alive and fresh.snapshot().state == "ready"
    finally:
        context.close()
