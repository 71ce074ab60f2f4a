"""The scene viewer from an origin of another site (issue 16, item 1): which origin a trial page
loads it from, and the pages' Content-Security-Policy that allows exactly that framing."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.core.config import Settings
from server.web.viewer_origin import viewer_framers, viewer_origin
from tests.e2e.support import build_app, create_study, make_settings

PROTOCOL = Path(__file__).parent / "e2e" / "protocol_e2e.yaml"


@pytest.mark.parametrize(
    ("page", "viewer"),
    [
        ("http://127.0.0.1:8000", "http://localhost:8000"),
        ("http://localhost:8000", "http://127.0.0.1:8000"),
        ("https://study.example.org", "https://study.example.org"),  # no twin: the page's own origin
    ],
)
def test_the_loopback_names_swap_by_default(page, viewer):
    assert viewer_origin(Settings(), page) == viewer


def test_a_configured_viewer_base_url_wins_and_may_be_framed_by_the_public_pages():
    settings = Settings(public_base_url="https://study.example.org", viewer_base_url="https://view.example.net/")
    assert settings.viewer_base_url == "https://view.example.net"
    assert viewer_origin(settings, "https://study.example.org") == "https://view.example.net"
    assert viewer_framers(settings, "https://view.example.net") == ["https://study.example.org"]


def test_a_viewer_base_url_must_be_http():
    with pytest.raises(ValueError, match="viewer_base_url must start with http:// or https://"):
        Settings(viewer_base_url="ftp://view.example.net")


def csp(response, directive: str) -> list[str]:
    policy = response.headers["content-security-policy"]
    match = re.search(rf"(?:^|; ){directive} ([^;]*)", policy)
    return match.group(1).split()


def test_the_trial_page_frames_its_viewer_origin_and_the_viewer_allows_that_page(tmp_path):
    app = build_app(make_settings(tmp_path, port=8611))
    with TestClient(app, base_url="http://127.0.0.1:8611") as client:
        person = create_study(app, PROTOCOL, 1, "http://127.0.0.1:8611")[0]
        from server.services import runs
        from server.services.enrolment import participant_by_token

        with app.state.session_factory() as db:
            participant = participant_by_token(db, person.token)
            for step in ("consent", "instructions"):
                runs.complete_step(db, participant, step, idempotency_key=f"k-{step}")
        page = client.get(f"/p/{person.token}")
        assert 'id="viewer"' in page.text
        assert f'src="http://localhost:8611/p/{person.token}/viewer/?' in page.text
        assert csp(page, "frame-src") == ["'self'", "http://localhost:8611"]
        assert csp(page, "frame-ancestors") == ["'none'"]
        viewer = client.get(f"http://localhost:8611/p/{person.token}/viewer/")
        assert viewer.status_code == 200
        assert csp(viewer, "frame-ancestors") == ["'self'", "http://127.0.0.1:8611"]
        assert b'source: "teleop-viewer"' in viewer.content
        assert client.get("http://localhost:8611/p/not-a-token/viewer/").status_code == 404
