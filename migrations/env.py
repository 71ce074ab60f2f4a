"""Alembic environment: runs the migrations against the engine or URL that the config carries.

:func:`server.storage.migrate.upgrade` passes an engine built by
:func:`server.storage.engine.make_engine`, so migrations run with the same SQLite pragmas and
PostgreSQL driver as the server. Run by hand: ``alembic -c migrations/alembic.ini -x db=URL upgrade head``.
"""

from __future__ import annotations

from alembic import context

from server.storage.engine import make_engine
from server.storage.tables import Base

config = context.config
target_metadata = Base.metadata


def _engine():
    engine = config.attributes.get("engine")
    if engine is not None:
        return engine, False
    url = context.get_x_argument(as_dictionary=True).get("db") or config.get_main_option("sqlalchemy.url")
    if not url:
        raise RuntimeError("no database: pass -x db=URL to alembic, or use `teleop-study db upgrade --db URL`")
    return make_engine(url), True


def run_migrations_offline() -> None:
    url = context.get_x_argument(as_dictionary=True).get("db") or config.get_main_option("sqlalchemy.url")
    context.configure(url=url, target_metadata=target_metadata, literal_binds=True, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    engine, owned = _engine()
    try:
        with engine.connect() as connection:
            context.configure(
                connection=connection,
                target_metadata=target_metadata,
                render_as_batch=connection.dialect.name == "sqlite",
            )
            with context.begin_transaction():
                context.run_migrations()
    finally:
        if owned:
            engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
