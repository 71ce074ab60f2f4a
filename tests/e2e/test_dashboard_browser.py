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

from tests.e2e.support import ServerThread, build_app, create_study, free_port, make_settings
# The browser, its pages (with the simulated gamepad) and the screenshot folder are the participant tests'.
from tests.e2e.test_browser import PROTOCOL, browser, page, pytestmark, shots  # noqa: F401

PASSWORD = "correct horse battery"
LINK = re.compile(r"http://127\.0\.0\.1:\d+/p/[A-Za-z0-9_-]{32}")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    from server.services import accounts

    settings = make_settings(tmp_path_factory.mktemp("dash-e2e"), max_live_sessions=1)
    app = build_app(settings)
    with ServerThread(app, free_port()) as server:
        people = create_study(app, PROTOCOL, 4, server.url)
        with app.state.session_factory() as db:
            accounts.create_user(db, username="erin", role="experimenter", password=PASSWORD, actor="test")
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
