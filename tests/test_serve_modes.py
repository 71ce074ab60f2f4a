"""``serve``'s mode: development only for a fresh database on a loopback host, never a changed account
nor a new participant in an existing study, and ``/docs`` only in development."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from server.api.app import create_app
from server.cli import main
from server.commands.serve import prepare, startup_lines
from server.core.config import Settings
from server.kernel.errors import ConfigError
from server.services import accounts
from server.storage import make_engine, make_session_factory
from server.storage.tables import AuditEntry, AuthToken, Participant, Study

PASSWORD = "correct horse battery"


def settings_for(tmp_path, **overrides) -> Settings:
    return Settings(database_url=f"sqlite:///{tmp_path / 'serve.db'}", data_dir=tmp_path, **overrides)


def session_of(settings: Settings):
    engine = make_engine(settings.resolved_database_url)
    return engine, make_session_factory(engine)()


def test_a_fresh_database_starts_in_development_and_every_later_start_in_production(tmp_path):
    settings = settings_for(tmp_path)
    first = prepare(settings)
    assert (first.environment, first.demo_created) == ("development", True)
    assert first.admin_password and first.demo_link
    lines = startup_lines(settings, first)
    assert any(line.startswith("  mode: development") for line in lines)
    assert any(f"admin / {first.admin_password} (shown once" in line for line in lines)

    for explicit in (None, "development"):  # asked for or not, the second start changes nothing
        again = prepare(settings.model_copy(update={"environment": explicit}))
        assert again.environment == (explicit or "production")
        assert (again.admin_password, again.demo_link, again.demo_created) == (None, None, False)
    engine, db = session_of(settings)
    with db:
        assert accounts.authenticate(db, username="admin", password=first.admin_password).role == "admin"
        assert db.scalar(select(func.count(Participant.id))) == 1  # the one demo participant, in the demo study
        assert db.scalars(select(Study.name)).all() == ["demo"]
    engine.dispose()


def test_a_database_with_an_account_starts_in_production(tmp_path):
    settings = settings_for(tmp_path)
    prepare(settings, demo=False)  # migrates; development on the empty database creates admin
    engine, db = session_of(settings)
    with db:
        accounts.set_password(db, username="admin", password=PASSWORD, actor="test")
    engine.dispose()
    prepared = prepare(settings, demo=False)
    assert prepared.environment == "production" and prepared.admin_password is None
    assert any(line.startswith("  mode: production") for line in startup_lines(settings, prepared))
    engine, db = session_of(settings)
    with db:
        assert accounts.authenticate(db, username="admin", password=PASSWORD).username == "admin"
    engine.dispose()


def test_development_mode_is_refused_on_a_host_that_is_not_loopback(tmp_path):
    with pytest.raises(ConfigError) as refused:
        prepare(settings_for(tmp_path, host="0.0.0.0", environment="development"), demo=False)
    assert str(refused.value) == (
        "development mode runs on a loopback host only (127.0.0.1, localhost or ::1), not '0.0.0.0'; "
        "serve other hosts with --environment production (TELEOP_ENVIRONMENT=production)"
    )
    # Left to decide, a fresh database on such a host runs in production and creates no account.
    prepared = prepare(settings_for(tmp_path, host="0.0.0.0"), demo=False)
    assert (prepared.environment, prepared.admin_password) == ("production", None)


@pytest.mark.parametrize(("environment", "served"), [("development", True), ("production", False), (None, False)])
def test_docs_are_served_in_development_only(tmp_path, environment, served):
    from tests.e2e.support import make_settings

    settings = make_settings(tmp_path, environment=environment)
    with TestClient(create_app(settings)) as client:
        assert (client.get("/docs").status_code == 200) is served
        assert client.get("/redoc").status_code == 404
        assert client.get("/openapi.json").status_code == 200


def test_user_password_replaces_the_password_revokes_tokens_and_is_audited(tmp_path, capsys):
    settings = settings_for(tmp_path)
    url = settings.resolved_database_url
    assert main(["db", "upgrade", "--db", url]) == 0
    assert main(["user", "create", "--db", url, "--username", "erin", "--role", "experimenter",
                 "--password", PASSWORD]) == 0
    engine, db = session_of(settings)
    with db:
        user = accounts.authenticate(db, username="erin", password=PASSWORD)
        accounts.issue_token(db, user, ttl_s=60)
    assert main(["user", "password", "--db", url, "--username", "erin"]) == 0
    new = capsys.readouterr().out.split("password (shown once): ")[1].strip()
    with db:
        assert accounts.authenticate(db, username="erin", password=new).username == "erin"
        with pytest.raises(accounts.AuthenticationError):
            accounts.authenticate(db, username="erin", password=PASSWORD)
        assert db.scalar(select(func.count(AuthToken.id)).where(AuthToken.revoked_at.is_(None))) == 0
        assert db.scalar(select(func.count(AuditEntry.id)).where(AuditEntry.action == "user.password")) == 1
    engine.dispose()
    assert main(["user", "password", "--db", url, "--username", "nobody", "--password", PASSWORD]) == 2
    assert capsys.readouterr().err == "error: no user 'nobody'\n"


def test_the_docs_page_loads_swagger_ui_from_the_package_and_nothing_from_the_network(tmp_path):
    import re

    from tests.e2e.support import make_settings

    with TestClient(create_app(make_settings(tmp_path, environment="development"))) as client:
        page = client.get("/docs").text
        urls = re.findall(r"""(?:src|href)=['"]([^'"]+)['"]""", page) + re.findall(r"""url: *['"]([^'"]+)['"]""", page)
        assert sorted(urls) == ["/docs/assets/favicon-32x32.png", "/docs/assets/swagger-ui-bundle.js",
                                "/docs/assets/swagger-ui.css", "/openapi.json"]
        assert '"validatorUrl": null' in page  # no badge fetched from the validator service
        script = client.get("/docs/assets/swagger-ui-bundle.js")
        assert script.status_code == 200 and script.headers["content-type"].startswith("text/javascript")
        assert len(script.content) > 1_000_000 and b"SwaggerUIBundle" in script.content
        assert client.get("/docs/assets/swagger-ui.css").headers["content-type"].startswith("text/css")
        for name in ("LICENSE", "README.md", "..%2Fapp.py", "swagger-ui-bundle.js.LICENSE.txt"):
            assert client.get(f"/docs/assets/{name}").status_code == 404, name
    with TestClient(create_app(make_settings(tmp_path, environment="production"))) as client:
        assert client.get("/docs/assets/swagger-ui-bundle.js").status_code == 404


def test_serve_says_how_the_simulation_threads_will_be_scheduled(tmp_path, monkeypatch):
    import os

    from pydantic import ValidationError

    from server.live.ticker import realtime_permitted

    prepared = prepare(settings_for(tmp_path), demo=False)

    def line(**overrides) -> str:
        lines = startup_lines(settings_for(tmp_path, **overrides), prepared)
        return next(line for line in lines if line.startswith("  live sessions' simulation threads: "))

    assert "normal policy (TELEOP_LIVE_REALTIME_PRIORITY=0)" in line(live_realtime_priority=0)
    if realtime_permitted(10) is None:
        assert line().endswith("real-time, SCHED_FIFO at priority 10")  # the default
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: (_ for _ in ()).throw(PermissionError()))
    assert "normal policy: SCHED_FIFO at priority 10 is not permitted: the server needs CAP_SYS_NICE" in line()
    with pytest.raises(ValidationError, match="live_realtime_priority"):
        settings_for(tmp_path, live_realtime_priority=100)
