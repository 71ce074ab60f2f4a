"""The experimenter's side in headless Debian Chromium: enrolment, links, the data download, the
sessions monitor, the live view, session slots and test runs.

One uvicorn server (one live-session slot, so that a slot held too long shows at once) and one
browser serve the module. Screenshots go to ``$TELEOP_E2E_SCREENSHOTS`` when set, else to the
test's temporary directory.
"""

from __future__ import annotations

import io
import re
import zipfile

import httpx
import pytest

from tests.e2e import support
from tests.e2e.support import ServerThread, build_app, create_study, free_port, make_settings, wait_until
# The browser, its pages (with the simulated gamepad) and the screenshot folder are the participant tests'.
from tests.e2e.test_browser import (  # noqa: F401
    HIDE_VIEWER_SCRIPT,
    PROTOCOL,
    page,
    pytestmark,
    session_participant,
    shots,
    until_js,
)

PASSWORD = "correct horse battery"
LINK = re.compile(r"http://127\.0\.0\.1:\d+/p/[A-Za-z0-9_-]{32}")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    from server.services import accounts, membership, studies

    settings = make_settings(tmp_path_factory.mktemp("dash-e2e"), max_live_sessions=1)
    app = build_app(settings)
    with ServerThread(app, free_port()) as server:
        people = create_study(app, PROTOCOL, 4, server.url)
        with app.state.session_factory() as db:
            accounts.create_user(db, username="erin", role="experimenter", password=PASSWORD, actor="test")
            membership.set_member(db, studies.get_study(db, 1), username="erin", role="experimenter", actor="test")
        yield app, server, people


@pytest.fixture
def dash(page, site):
    """A logged-in experimenter's page that may use the clipboard and accepts every confirmation."""
    _app, server, _people = site
    page.context.grant_permissions(["clipboard-read", "clipboard-write"], origin=server.url)
    page.on("dialog", lambda dialog: dialog.accept())
    log_in(page, server)
    return page


def log_in(page, server) -> None:
    page.goto(f"{server.url}/dashboard/login")
    page.fill("#username", "erin")
    page.fill("#password", PASSWORD)
    page.click("#login-submit")
    page.wait_for_selector("text=Live sessions")


def participant_rows(page) -> list[str]:
    return page.locator("#participants tbody tr").evaluate_all("rows => rows.map(r => r.dataset.participant)")


def test_enrolment_shows_the_links_once_and_a_reload_enrols_nobody(site, dash, shots):
    _app, server, _people = site
    page = dash
    page.goto(f"{server.url}/dashboard/studies/1")
    before = participant_rows(page)
    page.fill("#enrol-n", "2")
    page.click("#enrol-submit")
    page.wait_for_selector("#links")
    assert re.search(r"/dashboard/studies/1/links/[A-Za-z0-9_-]{22}$", page.url)
    links = LINK.findall(page.locator("#links").inner_text())
    assert len(set(links)) == 2
    page.screenshot(path=str(shots / "20_new_links.png"), full_page=True)
    page.reload()
    assert LINK.findall(page.locator("#links").inner_text()) == links
    page.click("#links tbody tr:first-child button[data-copy]")
    page.wait_for_selector("#links tbody tr:first-child button:text('Copied')")
    assert page.evaluate("navigator.clipboard.readText()") == links[0]
    page.click("#copy-all")
    assert page.evaluate("navigator.clipboard.readText()").split("\n") == links
    page.goto(f"{server.url}/dashboard/studies/1")
    assert len(participant_rows(page)) == len(before) + 2


def test_download_reissue_and_withdraw_from_the_study_page_with_the_one_login(site, dash, shots):
    app, server, people = site
    page = dash
    page.goto(f"{server.url}/dashboard/studies/1")
    page.screenshot(path=str(shots / "21_study_page.png"), full_page=True)
    with page.expect_download() as download:
        page.click("#download-data")
    assert download.value.suggested_filename == "web_e2e-export.zip"
    names = set(zipfile.ZipFile(download.value.path()).namelist())
    assert {"web_e2e/trials.csv", "web_e2e/surveys.csv", "web_e2e/manifest.json"} <= names
    # The dashboard's login is the API's: the same cookie reads the API, and exports the same zip.
    assert page.request.get(f"{server.url}/api/studies").json()[0]["name"] == "web_e2e"
    api = page.request.post(f"{server.url}/api/studies/web_e2e/export", headers={"origin": server.url})
    assert api.ok and set(zipfile.ZipFile(io.BytesIO(api.body())).namelist()) == names

    # Reissue: the new link works, the old one no longer does.
    old = people[0]
    page.click(f"tr[data-participant={old.code}] button:text('Reissue')")
    page.wait_for_selector("#links")
    assert "previous link no longer works" in page.locator("main").inner_text()
    (new_link,) = LINK.findall(page.locator("#links").inner_text())
    assert httpx.get(f"{server.url}/p/{old.token}").status_code == 404
    new_token = new_link.rsplit("/", 1)[1]
    assert httpx.get(f"{server.url}/p/{new_token}").status_code == 200

    # Withdraw: the row says so and offers nothing more.
    withdrawn = people[1]
    page.goto(f"{server.url}/dashboard/studies/1")
    page.click(f"tr[data-participant={withdrawn.code}] button:text('Withdraw')")
    page.wait_for_url(f"{server.url}/dashboard/studies/1")
    row = page.locator(f"tr[data-participant={withdrawn.code}]")
    assert "withdrawn" in row.inner_text() and row.locator("button").count() == 0


def test_a_failed_login_keeps_the_username(site, page):
    _app, server, _people = site
    page.goto(f"{server.url}/dashboard/login")
    page.fill("#username", "erin")
    page.fill("#password", "not the password")
    page.click("#login-submit")
    page.wait_for_selector("text=Wrong username or password.")
    assert page.input_value("#username") == "erin"
    assert page.input_value("#password") == ""


def test_saving_no_episodes_stays_in_the_dashboard_with_a_message(site, dash):
    _app, server, _people = site
    page = dash
    page.add_init_script(HIDE_VIEWER_SCRIPT)
    page.goto(f"{server.url}/dashboard/demos")
    page.click("#demo-start")
    page.wait_for_selector("#demo-save")
    try:
        page.click("#demo-save")
        page.wait_for_selector("#demo-error")
        assert page.url == f"{server.url}/dashboard/demos/save"
        assert "Nothing saved: no episodes recorded yet." in page.locator("#demo-error").inner_text()
        assert page.locator("#demo-stop").is_visible()  # still the recorder page, not an error page
    finally:
        page.click("#demo-stop")
        page.wait_for_selector("#demo-start")


def test_the_monitor_refreshes_and_the_live_view_reads_as_words(site, dash, shots):
    app, server, people = site
    page = dash
    person = people[2]
    page.add_init_script(HIDE_VIEWER_SCRIPT)
    page.goto(f"{server.url}/dashboard")
    assert "Nobody is on a trial page right now." in page.locator("#sessions").inner_text()
    support.complete_page_steps(server.url, person.token)
    participant_ws = support.drive_trial(server.url, person.token, seconds=0.2, finish=False)
    participant_id = session_participant(app, person)
    try:
        # The monitor shows the new session without a reload.
        until_js(page, "document.querySelector('#live tbody tr').textContent.includes('running')", timeout_s=15)
        row = page.locator("#live tbody tr").first.inner_text()
        assert "Practice trial 1 · Practice blocks" in row and "practice.1" not in row
        assert re.search(r"\b\d+ s\b", row)
        page.click(f"#live a[href='/dashboard/live/{participant_id}']")
        until_js(page, "document.querySelector('#status dd[data-key=state]').textContent === 'running'")
        assert page.locator("h1").inner_text().endswith("· live view")
        assert "Practice trial 1" in page.locator("#status dd[data-key=step]").inner_text()
        assert re.fullmatch(r"\d+ s", page.locator("#status dd[data-key=time_left_s]").inner_text())
        assert page.locator("#status dd[data-key=task]").inner_text() == "Practice blocks"
        until_js(page, "document.querySelector('#loop dd[data-key=real_time_factor]').textContent.endsWith('real time')")
        assert page.is_enabled("#abort-button") and page.is_enabled("#reset-button")
        page.screenshot(path=str(shots / "22_live_view.png"), full_page=True)
        page.click("#abort-button")
        until_js(page, "document.querySelector('#status dd[data-key=state]').textContent === 'ended'")
        until_js(page, "document.getElementById('abort-button').disabled")
        assert page.is_disabled("#reset-button")
        text = page.locator("main").inner_text()
        assert "practice.1" not in text and not re.search(r"\d\.\d{3}", text)
    finally:
        participant_ws.close()
        app.state.web.release(participant_id)


def progress_of(app, token: str) -> tuple[str | None, int]:
    """The kind of the participant's next step (None: finished) and how many trials they have left."""
    from server.services import runs
    from server.services.enrolment import participant_by_token, plan_of

    with app.state.session_factory() as db:
        participant = participant_by_token(db, token)
        progress = runs.progress(db, participant)
        left = sum(s.kind == "trial" and s.key not in progress.done for s in plan_of(participant).steps)
        return (None if progress.next_step is None else progress.next_step.kind), left


def run_to_the_end(app, server, token: str, *, after_trial=lambda trials_left: None) -> None:
    """Take a participant from consent through every trial and survey, as their pages would."""
    support.complete_page_steps(server.url, token)
    while (kind := progress_of(app, token)[0]) is not None:
        if kind == "trial":
            support.drive_trial(server.url, token, seconds=0.2)  # returns once the result is saved
            after_trial(progress_of(app, token)[1])
        else:
            support.answer_survey(server.url, token)


def test_a_finished_participant_frees_the_only_slot_at_once(site, dash, shots):
    """One slot: once participant 1's last trial is saved, participant 2 gets it (no ``ended · offline``)."""
    app, server, people = site
    page = dash
    first, second = people[3], people[2]

    def slot_held(trials_left: int) -> None:
        if trials_left:
            assert len(app.state.live) == 1  # a participant with trials to come keeps the session
        else:
            wait_until(lambda: len(app.state.live) == 0, timeout_s=3, message="the finished participant's slot")

    run_to_the_end(app, server, first.token, after_trial=slot_held)
    page.goto(f"{server.url}/dashboard")
    assert "(0 of 1 slots in use)" in page.locator("#sessions h2").inner_text()
    assert "offline" not in page.locator("#sessions").inner_text()
    ws = support.drive_trial(server.url, second.token, seconds=0.2, finish=False)
    try:
        until_js(page, "document.querySelector('#sessions h2').textContent.includes('1 of 1 slots')", timeout_s=15)
        page.screenshot(path=str(shots / "23_slot_reused.png"), full_page=True)
    finally:
        ws.close()
        app.state.web.release(session_participant(app, second))


def exported_participants(page, server, *, include_test_runs: bool) -> set[str]:
    page.goto(f"{server.url}/dashboard/studies/1")
    if include_test_runs:
        page.check("#include-test-runs")
    with page.expect_download() as download:
        page.click("#download-data")
    with zipfile.ZipFile(download.value.path()) as zipped:
        rows = zipped.read("web_e2e/trials.csv").decode().splitlines()[1:]
    return {row.split(",")[1] for row in rows}


def test_an_experimenter_tries_the_protocol_without_landing_in_the_data(site, dash, shots):
    app, server, _people = site
    page = dash
    page.goto(f"{server.url}/dashboard")
    enrolled = page.locator("#studies tbody tr").first.inner_text()
    page.goto(f"{server.url}/dashboard/studies/1")
    with page.expect_popup() as popup_info:
        page.click("#test-run")
    popup = popup_info.value
    popup.wait_for_selector("#agree")
    assert "This is a test of the study pages." in popup.locator("main").inner_text()
    token = popup.url.rsplit("/p/", 1)[1]
    popup.close()
    run_to_the_end(app, server, token)

    page.goto(f"{server.url}/dashboard/studies/1")
    row = page.locator("tr[data-participant=T001]")
    assert "test run" in row.inner_text() and "completed" in row.inner_text()
    page.screenshot(path=str(shots / "24_study_page_with_test_run.png"), full_page=True)
    page.goto(f"{server.url}/dashboard")
    assert page.locator("#studies tbody tr").first.inner_text() == enrolled  # no participant more
    assert "T001" not in exported_participants(page, server, include_test_runs=False)
    assert "T001" in exported_participants(page, server, include_test_runs=True)
