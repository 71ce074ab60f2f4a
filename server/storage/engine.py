"""Engines and sessions for the embedded SQLite default and for PostgreSQL.

* SQLite: every connection runs with ``journal_mode=WAL`` (readers never block the writer),
  ``synchronous=FULL`` (a committed result survives a crash or power loss, not only a killed
  process), ``foreign_keys=ON`` and a ``busy_timeout``. Every transaction starts with
  ``BEGIN IMMEDIATE``, so it holds the write lock from its first statement: two processes that read
  a counter and then write it serialise instead of failing with "database is locked" halfway. Long
  read-only work (exports) opts out with :func:`begin_read_snapshot`.
* PostgreSQL: plain ``postgresql://`` (or ``postgres://``) URLs get the psycopg 3 driver. Allocation
  locks the study row with ``SELECT ... FOR UPDATE``.

Nothing is created at import: :func:`make_engine` and :func:`make_session_factory` are factories.
"""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.orm import Session, sessionmaker

from server.kernel.errors import ConfigError

DEFAULT_BUSY_TIMEOUT_MS = 10_000
#: Connection execution option: "DEFERRED" makes an SQLite transaction a reader (see begin_read_snapshot).
SQLITE_BEGIN_OPTION = "teleop_sqlite_begin"


def normalize_url(url: str | URL) -> URL:
    """Parse a database URL; plain PostgreSQL URLs get the psycopg 3 driver.

    Only SQLite and PostgreSQL are supported; anything else is a :class:`ConfigError`.
    """
    text = str(url) if isinstance(url, URL) else url
    if text.startswith("postgres://"):
        text = "postgresql://" + text[len("postgres://") :]
    try:
        parsed = make_url(text)
    except ArgumentError:
        raise ConfigError(
            f"cannot parse database URL {text!r}; use sqlite:///path/to/file.db or "
            "postgresql://user@host:5432/dbname"
        ) from None
    if parsed.drivername in ("postgresql", "postgresql+psycopg2"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    if parsed.get_backend_name() not in ("sqlite", "postgresql"):
        raise ConfigError(
            f"unsupported database {parsed.get_backend_name()!r} in {parsed.render_as_string(hide_password=True)!r}; "
            "use sqlite:///path or postgresql://..."
        )
    return parsed


def is_sqlite(engine_or_url: Engine | URL | str) -> bool:
    url = engine_or_url.url if isinstance(engine_or_url, Engine) else normalize_url(engine_or_url)
    return url.get_backend_name() == "sqlite"


def make_engine(url: str | URL, *, busy_timeout_ms: int = DEFAULT_BUSY_TIMEOUT_MS, echo: bool = False) -> Engine:
    """An engine for ``url`` with the project's SQLite pragmas or PostgreSQL driver.

    For a file-based SQLite URL the file's directory is created if it does not exist.

    Args:
        url: ``sqlite:///path`` or ``postgresql://...``.
        busy_timeout_ms: How long an SQLite connection waits for a lock, in [ms].
        echo: Log every statement.
    """
    parsed = normalize_url(url)
    if parsed.get_backend_name() == "postgresql":
        return create_engine(parsed, echo=echo, pool_pre_ping=True)

    database = parsed.database or ""
    if database and database != ":memory:" and not database.startswith("file:"):
        Path(database).expanduser().parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        parsed,
        echo=echo,
        connect_args={"timeout": busy_timeout_ms / 1000.0, "check_same_thread": False},
    )

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection, _record) -> None:  # noqa: ANN001 (DB-API objects)
        # Take over transaction control from the sqlite3 module, so BEGIN IMMEDIATE below is ours.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA synchronous=FULL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection) -> None:  # noqa: ANN001
        mode = connection.get_execution_options().get(SQLITE_BEGIN_OPTION, "IMMEDIATE")
        connection.exec_driver_sql(f"BEGIN {'DEFERRED' if mode == 'DEFERRED' else 'IMMEDIATE'}")

    return engine


def begin_read_snapshot(session: Session) -> None:
    """Start ``session``'s next transaction as a read-only snapshot that does not block writers.

    On SQLite the transaction begins DEFERRED (in WAL mode a reader sees one consistent snapshot and
    never holds the write lock), so a long export does not stall live sessions; on PostgreSQL it is
    an ordinary transaction. Call it when no transaction is open (after a commit).
    """
    session.connection(execution_options={SQLITE_BEGIN_OPTION: "DEFERRED"})


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    """Sessions bound to ``engine``. Objects stay readable after commit (``expire_on_commit=False``)."""
    return sessionmaker(bind=engine, expire_on_commit=False)
