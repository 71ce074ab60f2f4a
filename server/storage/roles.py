"""The PostgreSQL role split: migrations run as the database's owner, the server as a role that
may read and write the study tables but only add to the audit log.

A role that owns ``audit_log`` could ``ALTER TABLE audit_log DISABLE TRIGGER`` and then rewrite
history; the append-only triggers hold only against a role that does not own the table. The
operator creates the role (``CREATE ROLE teleop_app LOGIN PASSWORD '...'``), runs
``teleop-study db upgrade`` and then ``teleop-study db grant-app-role teleop_app`` as the owner,
and serves with ``TELEOP_DATABASE_URL=postgresql://teleop_app:...@host/db``. The grants cover the
tables that exist, so the command is run again after every ``db upgrade``; it is idempotent.
"""

from __future__ import annotations

import re

from sqlalchemy import Engine, text

from server.kernel.errors import ConfigError

ROLE_PATTERN = re.compile(r"^[a-z_][a-z0-9_]{0,62}$")

#: What the server's role may do: everything on the study tables, only SELECT and INSERT on the
#: audit log, only SELECT on Alembic's revision table; it owns nothing, so it can alter nothing.
APP_ROLE_GRANTS = (
    "GRANT CONNECT ON DATABASE {database} TO {role}",
    "GRANT USAGE ON SCHEMA public TO {role}",
    "GRANT SELECT, INSERT, UPDATE, DELETE ON ALL TABLES IN SCHEMA public TO {role}",
    "GRANT USAGE, SELECT ON ALL SEQUENCES IN SCHEMA public TO {role}",
    "REVOKE UPDATE, DELETE, TRUNCATE, REFERENCES, TRIGGER ON audit_log FROM {role}",
    "REVOKE INSERT, UPDATE, DELETE, TRUNCATE, REFERENCES, TRIGGER ON alembic_version FROM {role}",
)


def grant_app_role(engine: Engine, role: str) -> list[str]:
    """Give the existing PostgreSQL role ``role`` what the server needs on ``engine``'s database,
    and no more (see :data:`APP_ROLE_GRANTS`). Returns the statements run.

    Raises:
        ConfigError: Not PostgreSQL, a malformed role name, a role that does not exist or owns
            the audit log, or a database that is not migrated.
    """
    if engine.dialect.name != "postgresql":
        raise ConfigError(f"database roles exist on PostgreSQL only; this database is {engine.dialect.name}")
    if not ROLE_PATTERN.match(role):
        raise ConfigError(f"invalid role name {role!r}: use 1-63 lower-case letters, digits or _, not starting with a digit")
    with engine.begin() as connection:
        if connection.scalar(text("SELECT 1 FROM pg_roles WHERE rolname = :role"), {"role": role}) is None:
            raise ConfigError(f"no PostgreSQL role {role!r}; create it first: CREATE ROLE {role} LOGIN PASSWORD '...'")
        owner = connection.scalar(text("SELECT tableowner FROM pg_tables WHERE tablename = 'audit_log'"))
        if owner is None:
            raise ConfigError("the database has no audit_log table; run teleop-study db upgrade first (as its owner)")
        if owner == role:
            raise ConfigError(f"role {role!r} owns the audit log; the server's role must be another one")
        quote = engine.dialect.identifier_preparer.quote
        names = {"role": quote(role), "database": quote(connection.scalar(text("SELECT current_database()")))}
        statements = [statement.format(**names) for statement in APP_ROLE_GRANTS]
        for statement in statements:
            connection.execute(text(statement))
    return statements
