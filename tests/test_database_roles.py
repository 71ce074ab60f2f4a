"""The PostgreSQL role split: migrations as the owner, the server as a role that runs every service
but can only add to the audit log (no UPDATE, DELETE, TRUNCATE or ALTER on it)."""

from __future__ import annotations

import uuid

import pytest
from sqlalchemy import func, select, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ProgrammingError

from server.cli import main
from server.commands.serve import prepare
from server.core.config import Settings
from server.services import accounts
from server.storage import make_engine, make_session_factory, upgrade
from server.storage.tables import AuditEntry, Study
from tests.conftest import _pg_admin_connect

PASSWORD = "correct horse battery"

pytestmark = pytest.mark.postgres


@pytest.fixture
def app_role(postgres_url):
    """A fresh login role (trust authentication on the local server); dropped afterwards."""
    role = f"teleop_app_{uuid.uuid4().hex[:10]}"
    with _pg_admin_connect() as admin:
        admin.execute(f"CREATE ROLE {role} LOGIN")
    try:
        yield role
    finally:
        owner = make_engine(postgres_url)
        with owner.begin() as connection:
            connection.execute(text(f"DROP OWNED BY {role}"))
        owner.dispose()
        with _pg_admin_connect() as admin:
            admin.execute(f"DROP ROLE IF EXISTS {role}")


def as_role(url: str, role: str) -> str:
    return make_url(url).set(username=role).render_as_string(hide_password=False)


def test_the_server_role_runs_the_services_but_cannot_rewrite_the_audit_log(postgres_url, app_role, capsys):
    upgrade(postgres_url)  # as the owner
    assert main(["db", "grant-app-role", app_role, "--db", postgres_url]) == 0
    assert "cannot change or delete the audit log" in capsys.readouterr().out
    app_url = as_role(postgres_url, app_role)

    # serve's start as that role: the schema is at head, the demo study and its audit entry go in.
    prepared = prepare(Settings(database_url=app_url, environment="production"))
    assert prepared.demo_created
    engine = make_engine(app_url)
    with make_session_factory(engine)() as db:
        assert db.scalar(select(func.current_user())) == app_role
        accounts.create_user(db, username="erin", role="experimenter", password=PASSWORD, actor="test")
        assert db.scalar(select(Study.name)) == "demo"
        entries = db.scalar(select(func.count(AuditEntry.id)))
        assert entries >= 2
    for statement, refusal in (
        ("UPDATE audit_log SET actor = 'someone else'", "permission denied for table audit_log"),
        ("DELETE FROM audit_log", "permission denied for table audit_log"),
        ("TRUNCATE audit_log", "permission denied for table audit_log"),
        ("ALTER TABLE audit_log DISABLE TRIGGER ALL", "must be owner of table audit_log"),
        ("DROP TABLE audit_log", "must be owner of table audit_log"),
        ("UPDATE alembic_version SET version_num = 'x'", "permission denied for table alembic_version"),
    ):
        with engine.connect() as connection, pytest.raises(ProgrammingError, match=refusal):
            connection.execute(text(statement))
    with make_session_factory(engine)() as db:
        assert db.scalar(select(func.count(AuditEntry.id))) == entries
    engine.dispose()


def test_grant_app_role_names_what_is_wrong(postgres_url, sqlite_url, capsys):
    upgrade(postgres_url)
    assert main(["db", "grant-app-role", "nobody_here", "--db", postgres_url]) == 2
    assert capsys.readouterr().err == (
        "error: no PostgreSQL role 'nobody_here'; create it first: CREATE ROLE nobody_here LOGIN PASSWORD '...'\n"
    )
    assert main(["db", "grant-app-role", "Robert'); DROP", "--db", postgres_url]) == 2
    assert "invalid role name" in capsys.readouterr().err
    assert main(["db", "grant-app-role", "postgres", "--db", postgres_url]) == 2
    assert capsys.readouterr().err == "error: role 'postgres' owns the audit log; the server's role must be another one\n"
    assert main(["db", "grant-app-role", "teleop_app", "--db", sqlite_url]) == 2
    assert capsys.readouterr().err == "error: database roles exist on PostgreSQL only; this database is sqlite\n"
