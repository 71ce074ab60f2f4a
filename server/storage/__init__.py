"""Persistence: SQLAlchemy models, engines and sessions, migrations, and the tick-batch format."""

from server.storage.engine import is_sqlite, make_engine, make_session_factory, normalize_url
from server.storage.migrate import current_revision, head_revision, upgrade

__all__ = [
    "current_revision",
    "head_revision",
    "is_sqlite",
    "make_engine",
    "make_session_factory",
    "normalize_url",
    "upgrade",
]
