"""Account administration, each step in the audit log: disabling and enabling an account, setting a
password and revoking login tokens (API and command line), and the record of logins."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from server.cli import main
from server.services import accounts
from server.storage.tables import AuditEntry
from tests.e2e.support import build_app, make_settings

PASSWORD = "correct horse battery"
NEW_PASSWORD = "another long passphrase"


@pytest.fixture
def admin_api(tmp_path):
    app = build_app(make_settings(tmp_path))
    with app.state.session_factory() as db:
        accounts.create_user(db, username="root", role="admin", password=PASSWORD, actor="test")
        accounts.create_user(db, username="erin", role="experimenter", password=PASSWORD, actor="test")
    with TestClient(app) as client:
        yield client, app


def token_of(client: TestClient, username: str, password: str = PASSWORD) -> dict[str, str]:
    response = client.post("/api/auth/login", json={"username": username, "password": password})
    client.cookies.clear()
    assert response.status_code == 200, response.text
    return {"Authorization": f"Bearer {response.json()['access_token']}"}


def audit_rows(app, prefix: str) -> list[tuple]:
    with app.state.session_factory() as db:
        rows = db.execute(
            select(AuditEntry.actor, AuditEntry.action, AuditEntry.detail)
            .where(AuditEntry.action.like(f"{prefix}%")).order_by(AuditEntry.id)
        ).all()
    return [tuple(row) for row in rows]


def test_disabling_an_account_ends_its_logins_and_enabling_restores_them(admin_api):
    client, app = admin_api
    root, erin = token_of(client, "root"), token_of(client, "erin")
    assert client.post("/api/users/erin/disable", headers=erin).status_code == 403  # admins only
    disabled = client.post("/api/users/erin/disable", headers=root)
    assert disabled.status_code == 200 and disabled.json()["is_active"] is False
    assert client.get("/api/auth/me", headers=erin).status_code == 401  # the token is revoked
    refused = client.post("/api/auth/login", json={"username": "erin", "password": PASSWORD})
    assert refused.status_code == 401 and refused.json()["detail"] == "wrong username or password"
    assert client.post("/api/users/erin/enable", headers=root).json()["is_active"] is True
    token_of(client, "erin")
    assert audit_rows(app, "user.")[-2:] == [
        ("user:root", "user.disable", {"username": "erin", "tokens_revoked": 1}),
        ("user:root", "user.enable", {"username": "erin", "tokens_revoked": 0}),
    ]
    missing = client.post("/api/users/nobody/disable", headers=root)
    assert missing.status_code == 404 and missing.json()["detail"] == "no user 'nobody'"


def test_an_admin_sets_a_password_and_revokes_tokens(admin_api):
    client, app = admin_api
    root = token_of(client, "root")
    first, second = token_of(client, "erin"), token_of(client, "erin")
    revoked = client.post("/api/users/erin/revoke-tokens", headers=root)
    assert revoked.json() == {"revoked": 2}
    assert client.get("/api/auth/me", headers=first).status_code == 401
    assert client.get("/api/auth/me", headers=second).status_code == 401
    token = token_of(client, "erin")
    weak = client.put("/api/users/erin/password", json={"password": "short"}, headers=root)
    assert weak.status_code == 422
    assert client.put("/api/users/erin/password", json={"password": NEW_PASSWORD}, headers=root).status_code == 200
    assert client.get("/api/auth/me", headers=token).status_code == 401
    token_of(client, "erin", NEW_PASSWORD)
    assert audit_rows(app, "user.")[-2:] == [
        ("user:root", "user.revoke_tokens", {"username": "erin", "tokens_revoked": 2}),
        ("user:root", "user.password", {"username": "erin", "tokens_revoked": 1}),
    ]


def test_logins_to_accounts_are_audited_and_guesses_at_names_are_not(admin_api):
    client, app = admin_api
    client.post("/api/auth/login", json={"username": "erin", "password": "not the password"})
    token_of(client, "erin")
    client.post("/dashboard/login", data={"username": "erin", "password": PASSWORD},
                headers={"origin": "http://testserver"}, follow_redirects=False)
    client.post("/api/auth/login", json={"username": "no_such_name", "password": "my real password maybe"})
    assert audit_rows(app, "auth.") == [
        ("client:testclient", "auth.login_failed", {"username": "erin", "client": "testclient"}),
        ("user:erin", "auth.login", {"username": "erin", "client": "testclient"}),
        ("user:erin", "auth.login", {"username": "erin", "client": "testclient"}),
    ]


def test_the_command_line_disables_enables_and_revokes(tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    assert main(["db", "upgrade", "--db", url]) == 0
    assert main(["user", "create", "--db", url, "--username", "erin", "--role", "analyst", "--password", PASSWORD]) == 0
    assert main(["user", "disable", "--db", url, "--username", "erin"]) == 0
    assert main(["user", "enable", "--db", url, "--username", "erin"]) == 0
    assert main(["user", "revoke-tokens", "--db", url, "--username", "erin"]) == 0
    out = capsys.readouterr().out
    assert "account 'erin' disabled" in out and "account 'erin' enabled" in out
    assert "revoked 0 login token(s) of 'erin'" in out
    assert main(["user", "disable", "--db", url, "--username", "nobody"]) == 2
    assert capsys.readouterr().err == "error: no user 'nobody'\n"
