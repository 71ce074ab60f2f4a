"""Alembic, configured in code: ``upgrade(url)`` brings a database to the newest schema.

The migration scripts live in the ``migrations`` package (``migrations/env.py`` and
``migrations/versions/``), so they ship with the installed project; no ``alembic.ini`` is needed.
``migrations/alembic.ini`` exists for running the ``alembic`` command by hand
(``alembic -c migrations/alembic.ini -x db=URL upgrade head``).
"""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine

from server.storage.engine import make_engine, normalize_url

MIGRATIONS_DIR = Path(__file__).resolve().parents[2] / "migrations"


def alembic_config(url: str | None = None, *, engine: Engine | None = None) -> Config:
    """An Alembic config for the project's migrations, targeting ``engine`` or ``url``."""
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    if url is not None:
        rendered = normalize_url(url).render_as_string(hide_password=False)
        config.set_main_option("sqlalchemy.url", rendered.replace("%", "%%"))
    if engine is not None:
        config.attributes["engine"] = engine
    return config


def head_revision() -> str:
    """The newest revision of the shipped migrations."""
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    if head is None:  # pragma: no cover - the project always ships migrations
        raise RuntimeError(f"no migrations found in {MIGRATIONS_DIR}")
    return head


def current_revision(engine: Engine) -> str | None:
    """The revision a database is at, or None before the first migration."""
    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


def upgrade(url: str | None = None, *, engine: Engine | None = None, revision: str = "head") -> str:
    """Migrate a database to ``revision`` (default: the newest) and return the revision it is at."""
    if engine is None:
        if url is None:
            raise ValueError("upgrade needs a database url or an engine")
        engine = make_engine(url)
        try:
            command.upgrade(alembic_config(engine=engine), revision)
            return current_revision(engine) or ""
        finally:
            engine.dispose()
    command.upgrade(alembic_config(engine=engine), revision)
    return current_revision(engine) or ""
