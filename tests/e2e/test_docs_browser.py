"""The development server's /docs page renders the API in Chromium with every request to another
host refused: Swagger UI comes from the package, not a CDN."""

from __future__ import annotations

import pytest

from tests.e2e.support import CHROMIUM, ServerThread, build_app, chromium, free_port, make_settings

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)"),
]


def test_docs_render_offline(tmp_path):
    app = build_app(make_settings(tmp_path, environment="development"))
    with ServerThread(app, free_port()) as server, chromium() as browser:
        page = browser.new_page()
        refused: list[str] = []

        def only_this_server(route):
            if route.request.url.startswith(server.url):
                route.continue_()
            else:
                refused.append(route.request.url)
                route.abort()

        page.route("**/*", only_this_server)
        page.goto(f"{server.url}/docs")
        page.wait_for_selector(".swagger-ui .info .title", timeout=60_000)
        assert page.locator(".swagger-ui .info .title").inner_text().startswith("teleop-study")
        page.wait_for_selector("[data-path=\"/api/studies\"]", timeout=60_000)
        page.screenshot(path=str(tmp_path / "docs.png"))
        assert refused == []
