"""The study builder in headless Debian Chromium: a protocol file with two errors uploaded and shown
at its lines, fixed, previewed (the sequence table is the counterbalancing's), a checkpoint picked
from the list, the study created and participants enrolled, a second version published with its
diff; an analyst is turned away.

Screenshots go to ``$TELEOP_E2E_SCREENSHOTS`` when set, else to the test's temporary directory.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from server.protocols import build_plan, parse_protocol
from server.services import accounts, audit, studies
from tests.e2e.support import CHROMIUM, ServerThread, build_app, chromium, free_port, make_settings, wait_until

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)"),
]

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = (ROOT / "study_protocols" / "demo.yaml").read_text().replace("name: demo\n", "name: builder_e2e\n")
PASSWORD = "correct horse battery staple"


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    app = build_app(make_settings(tmp_path_factory.mktemp("builder-e2e")))
    with app.state.session_factory() as db:
        for name, role in (("erin", "experimenter"), ("ana", "analyst")):
            accounts.create_user(db, username=name, role=role, password=PASSWORD, actor="test")
    with ServerThread(app, free_port()) as server:
        yield app, server


@pytest.fixture
def browser_page(tmp_path):
    with chromium() as browser:
        context = browser.new_context(viewport={"width": 1200, "height": 900})
        context.set_default_timeout(120_000)
        page = context.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        yield page
        context.close()
        assert errors == []


@pytest.fixture
def shots(tmp_path) -> Path:
    directory = Path(os.environ.get("TELEOP_E2E_SCREENSHOTS") or tmp_path)
    directory.mkdir(parents=True, exist_ok=True)
    return directory


def log_in(page, server, username: str) -> None:
    page.goto(f"{server.url}/dashboard/login")
    page.fill("#username", username)
    page.fill("#password", PASSWORD)
    page.click("#login-submit")
    page.wait_for_selector("text=Studies")


def line_of(text: str, fragment: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), start=1) if fragment in line)


def editor_value(page) -> str:
    return page.eval_on_selector("#protocol-yaml", "element => element.value")


def test_build_create_enrol_and_publish_a_second_version(site, browser_page, shots, tmp_path):
    app, server = site
    page = browser_page
    log_in(page, server, "erin")
    page.click("#nav-builder")

    # Upload a file with two errors: both are listed and marked at their lines.
    broken = PROTOCOL.replace("robot: panda", "robot: pandaa", 1).replace("trials: 1, time_limit_s: 60}", "trials: 1, time_limit_s: -60}")
    upload = tmp_path / "broken.yaml"
    upload.write_text(broken)
    page.set_input_files("#protocol-file", str(upload))
    wait_until(lambda: editor_value(page) == broken, message="the file in the editor")
    page.click("#check")
    page.wait_for_selector("#problems")
    expected = [(line_of(broken, "robot: pandaa"), "robot"), (line_of(broken, "time_limit_s: -60"), "blocks.0.test.time_limit_s")]
    items = page.locator("#problems li")
    assert [(int(items.nth(i).get_attribute("data-line")), items.nth(i).get_attribute("data-path")) for i in range(items.count())] == expected
    assert "unknown robot 'pandaa'; known robots: gen3_lite, panda" in items.nth(0).inner_text()
    for line, _ in expected:
        assert page.locator(f"#L{line}").get_attribute("class") == "bad"
        assert page.locator(f"#L{line} code").inner_text() == broken.splitlines()[line - 1]
    page.click(f"#problems a[data-line='{expected[1][0]}']")  # jumps to the line in the editor
    selected = page.evaluate("() => { const e = document.getElementById('protocol-yaml'); return e.value.slice(e.selectionStart, e.selectionEnd); }")
    assert "time_limit_s: -60" in selected
    page.screenshot(path=str(shots / "builder_problems.png"), full_page=True)

    # Fix them and preview; pick another checkpoint from the list, then preview again.
    page.fill("#protocol-yaml", PROTOCOL)
    page.click("#preview")
    page.wait_for_selector("#plan")
    page.click("tr[data-file='scl_pouring.pt'] .use-checkpoint")
    assert "checkpoint: scl_pouring.pt" in editor_value(page)
    page.click("#preview")
    page.wait_for_selector("#plan")
    assert page.locator("tr.chosen").get_attribute("data-file") == "scl_pouring.pt"
    seed = int(page.input_value("#seed"))
    protocol = parse_protocol(editor_value(page))
    cells = page.locator("table.sequences td[data-block='pick_place']")
    shown = [cells.nth(i).inner_text().removeprefix("pick_place: ").split(" → ") for i in range(cells.count())]
    assert shown == [build_plan(protocol, "main", s, seed).blocks[1].labels for s in range(6)]
    page.screenshot(path=str(shots / "builder_preview.png"), full_page=True)

    # Create the study and enrol from the dashboard.
    page.click("#create")
    page.wait_for_selector("#enrol-n")
    page.fill("#enrol-n", "2")
    page.click("#enrol-submit")
    page.wait_for_selector("#links")
    assert page.locator("#links tbody tr").count() == 2
    assert page.locator("#links code.link").nth(0).inner_text().startswith("http")

    # A second version: the diff, then published and audited.
    with app.state.session_factory() as db:
        study = studies.get_study(db, "builder_e2e")
        assert study.seed == seed
    page.goto(f"{server.url}/dashboard/studies/{study.id}")
    page.click("#edit-protocol")
    second = editor_value(page).replace("title: Robot teleoperation demo\n", "title: Robot teleoperation, second run\n")
    page.fill("#protocol-yaml", second)
    page.click("#compare")
    page.wait_for_selector("#diff")
    assert "+title: Robot teleoperation, second run" in page.locator("#diff").inner_text()
    assert "-title: Robot teleoperation demo" in page.locator("#diff").inner_text()
    page.click("#publish")
    page.wait_for_selector("#published")
    assert "Published protocol version 2" in page.locator("#published").inner_text()
    assert "+title: Robot teleoperation, second run" in page.locator("#diff").inner_text()
    page.screenshot(path=str(shots / "builder_version.png"), full_page=True)
    with app.state.session_factory() as db:
        assert [e.action for e in audit.entries(db, study_id=study.id)][-1] == "study.protocol_update"


def test_an_analyst_cannot_reach_the_builder(site, browser_page):
    _app, server = site
    page = browser_page
    log_in(page, server, "ana")
    assert page.locator("#nav-builder").count() == 0
    response = page.goto(f"{server.url}/dashboard/builder")
    assert response.status == 403
    assert "Role 'analyst' may not open this page" in page.inner_text("main")
