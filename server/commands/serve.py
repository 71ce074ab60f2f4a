"""``teleop-study serve``: the study server with its embedded database.

On start it migrates the database (default ``sqlite:///data/teleop-study.db``), creates the demo study
from ``study_protocols/demo.yaml`` if no study of that name exists, and prints the server's address.
A fresh database (no study, no account) on a loopback host runs in development mode: ``serve``
creates the ``admin`` account and one demo participant, prints their password and link once, and
serves ``/docs``. Any other database, or any other host, runs in production mode unless told
otherwise, and development mode is refused on a host that is not loopback. No start ever changes an
existing account or enrols a participant into a study that already existed.
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
from dataclasses import dataclass
from typing import Literal

from server.core.config import Settings


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "serve",
        help="run the study server",
        description=(
            "Run the study server: migrate the database, create the demo study if it is missing, "
            "and serve the API (and the participant pages) over HTTP. Settings also come from "
            "TELEOP_* environment variables (TELEOP_DATABASE_URL, TELEOP_PUBLIC_BASE_URL, "
            "TELEOP_ENVIRONMENT, ...)."
        ),
    )
    p.add_argument("--host", default=None, help="interface to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="TCP port (default 8000)")
    p.add_argument("--db", metavar="URL", default=None, help="database URL (default sqlite:///data/teleop-study.db)")
    p.add_argument("--base-url", default=None, help="origin of participant links (default http://HOST:PORT)")
    p.add_argument("--environment", choices=["development", "production"], default=None,
                   help="development creates an admin account on an empty database and serves /docs, loopback "
                   "hosts only (default: development for an empty database on loopback, else production)")
    p.add_argument("--no-demo", action="store_true", help="do not create the demo study")
    p.add_argument("--max-sessions", type=int, default=None,
                   help="participants on a trial page at once (default 8; one process each; with --ray "
                   "the cluster's room bounds them instead)")
    # Its own destination: the batch commands' --ray (args.ray) hands them a Ray executor; serve's
    # sessions join the cluster themselves.
    p.add_argument("--ray", dest="live_ray", metavar="ADDRESS", default=None,
                   help="run each live session in a Ray actor on the cluster at ADDRESS: auto (the cluster "
                   "this machine joined with `ray start`), HOST:PORT of the head, or local (a private "
                   "one); default $TELEOP_RAY_ADDRESS, else one process per session on this machine")
    p.add_argument("--log-level", default="warning", choices=["critical", "error", "warning", "info", "debug"],
                   help="server log level (default warning)")
    p.set_defaults(func=cmd_serve)


@dataclass(frozen=True)
class Prepared:
    """What :func:`prepare` did.

    Attributes:
        revision: Schema revision of the database.
        environment: The mode the server runs in (see :func:`~server.core.config.decide_environment`).
        demo_study: Name of the demo study, if it exists.
        demo_created: Whether this start created it.
        admin_password: The password of the ``admin`` account this start created (development mode on
            a database without accounts only; an existing account is never changed).
        demo_link: The link of the demo participant, enrolled when this start created the demo study
            (development mode only).
        interrupted: Attempts an earlier server left running (a crash or a kill), now flagged as
            interrupted (see :func:`~server.services.runs.interrupt_abandoned`).
    """

    revision: str
    environment: Literal["development", "production"]
    demo_study: str | None
    demo_created: bool
    admin_password: str | None
    demo_link: str | None = None
    interrupted: int = 0


def prepare(settings: Settings, *, demo: bool = True, still_running=None) -> Prepared:  # noqa: ANN001
    """Migrate the database, decide the mode, create the demo study if needed and, in development
    mode on a fresh database, the ``admin`` account and one demo participant. A broken demo protocol
    is reported on stderr and does not stop the server.

    ``still_running`` (participant id -> bool) spares the attempts of participants whose live
    session still runs on the cluster (``--ray``: another web server's, or one this server left
    running when it stopped); see :func:`~server.services.runs.interrupt_abandoned`.

    Raises:
        ConfigError: Development mode on a host that is not loopback.
    """
    from server.core.config import decide_environment
    from server.services import accounts, runs
    from server.storage import make_engine, make_session_factory, upgrade

    url = settings.resolved_database_url
    revision = upgrade(url)
    engine = make_engine(url, busy_timeout_ms=settings.sqlite_busy_timeout_ms)
    password, link = None, None
    try:
        with make_session_factory(engine)() as db:
            environment = decide_environment(settings, database_in_use=_in_use(db))
            interrupted = len(runs.interrupt_abandoned(db, still_running=still_running))
            demo_name, created = _ensure_demo_study(db, settings) if demo else (None, False)
            if environment == "development":
                password = accounts.create_development_admin(db)
                if created:
                    link = _enrol_demo_participant(db, settings, demo_name)
    finally:
        engine.dispose()
    return Prepared(
        revision=revision, environment=environment, demo_study=demo_name, demo_created=created,
        admin_password=password, demo_link=link, interrupted=interrupted,
    )


def _in_use(db) -> bool:  # noqa: ANN001 (a Session)
    """Whether the database holds a study or an account (then it is someone's real data)."""
    from sqlalchemy import exists, select

    from server.storage.tables import Study, User

    return bool(db.scalar(select(exists().where(Study.id.isnot(None))))) or bool(
        db.scalar(select(exists().where(User.id.isnot(None))))
    )


def _ensure_demo_study(db, settings: Settings) -> tuple[str | None, bool]:  # noqa: ANN001
    """The demo study's name (None if its protocol is broken) and whether it was created now."""
    from sqlalchemy import select

    from server.kernel.errors import TeleopStudyError
    from server.protocols import load_protocol
    from server.services import studies
    from server.storage.tables import Study

    try:
        protocol, source = load_protocol(settings.demo_protocol, checkpoint_dir=settings.checkpoint_dir)
        if db.scalar(select(Study).where(Study.name == protocol.name)) is not None:
            return protocol.name, False
        studies.create_study(db, protocol, source, actor="serve")
        return protocol.name, True
    except TeleopStudyError as exc:
        print(f"warning: demo study not created: {exc}", file=sys.stderr)
        return None, False


def _enrol_demo_participant(db, settings: Settings, demo_name: str) -> str | None:  # noqa: ANN001
    """Enrol the one demo participant of a just-created demo study; returns the link (shown once)."""
    from sqlalchemy import select

    from server.services import enrolment
    from server.storage.tables import Study

    study = db.scalar(select(Study).where(Study.name == demo_name))
    if study is None or study.enrolment != "open":
        return None
    (entry,) = enrolment.enroll(db, study, 1, actor="serve", base_url=settings.base_url)
    return entry.link


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.api.app import create_app
    from server.core.config import get_settings

    settings = get_settings(
        host=args.host, port=args.port, database_url=args.db, public_base_url=args.base_url,
        environment=args.environment, max_live_sessions=args.max_sessions, ray_address=args.live_ray,
    )
    still_running = None
    if settings.ray_address:
        from server.cluster import sessions_on_cluster
        from server.web.runtime import participant_session_key

        still_running = sessions_on_cluster(settings.ray_address, settings.ray_namespace, participant_session_key)
    prepared = prepare(settings, demo=not args.no_demo, still_running=still_running)
    settings = settings.model_copy(update={"environment": prepared.environment})
    print("\n".join(startup_lines(settings, prepared)), flush=True)
    uvicorn.Server(uvicorn_config(create_app(settings), settings, log_level=args.log_level)).run()
    return 0


def realtime_line(priority: int) -> str:
    """How this machine will schedule the live sessions' simulation threads, for the start-up lines."""
    from server.live.ticker import realtime_permitted

    if priority <= 0:
        return "the normal policy (TELEOP_LIVE_REALTIME_PRIORITY=0)"
    reason = realtime_permitted(priority)
    if reason is None:
        return f"real-time, SCHED_FIFO at priority {priority}"
    return f"the normal policy: {reason} (TELEOP_LIVE_REALTIME_PRIORITY=0 asks for the normal policy outright)"


def startup_lines(settings: Settings, prepared: Prepared) -> list[str]:
    """What ``serve`` prints at start: addresses, database, mode, and what to do next."""
    from server.storage import normalize_url

    shown_db = normalize_url(settings.resolved_database_url).render_as_string(hide_password=True)
    lines = [
        f"teleop-study serving at http://{settings.host}:{settings.port}",
        f"  experimenter dashboard: {settings.base_url}/dashboard/login",
        f"  database: {shown_db} (schema revision {prepared.revision})",
    ]
    if prepared.environment == "development":
        lines.append("  mode: development (loopback only; --environment production or TELEOP_ENVIRONMENT=production turns it off)")
        lines.append(f"  API documentation: {settings.base_url}/docs (Swagger UI, shipped with the package)")
    else:
        lines.append("  mode: production (no account is created or changed; no /docs)")
    if settings.ray_address:
        lines.append(f"  live sessions: Ray actors on the cluster at {settings.ray_address} "
                     f"(namespace {settings.ray_namespace})")
    else:
        lines.append(f"  live sessions' simulation threads: {realtime_line(settings.live_realtime_priority)}")
    if prepared.interrupted:
        lines.append(f"  trial attempts an earlier stop left running, now interrupted: {prepared.interrupted}")
    if prepared.demo_study:
        state = "created" if prepared.demo_created else "exists"
        lines.append(f"  demo study: {prepared.demo_study} ({state}); enrol with: "
                     f"teleop-study enroll {prepared.demo_study} --n 1 --db {settings.resolved_database_url}")
    if prepared.demo_link:
        lines.append(f"  participant link (demo study, shown once): {prepared.demo_link}")
    if prepared.admin_password:
        lines.append(f"  development admin login: admin / {prepared.admin_password} (shown once; change it with: "
                     "teleop-study user password --username admin)")
    else:
        lines.append("  log in with your account, or create one with: teleop-study user create --role admin --username NAME")
    return lines


def uvicorn_config(app, settings: Settings, *, log_level: str = "warning"):
    """The uvicorn configuration ``serve`` runs ``app`` with.

    Client addresses come from ``X-Forwarded-For`` only when the connection comes from one of
    ``settings.forwarded_allow_ips`` (a reverse proxy that sets the header); by default from no one,
    so that a client cannot pick its own address (the login pause is kept per address).
    """
    import uvicorn

    from server.api.app import WS_PER_MESSAGE_DEFLATE

    trusted = settings.forwarded_allow_ips.strip()
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        proxy_headers=bool(trusted),
        forwarded_allow_ips=trusted or None,
        ws_per_message_deflate=WS_PER_MESSAGE_DEFLATE,
    )
    # After the Config, which sets uvicorn's loggers up.
    access = logging.getLogger("uvicorn.access")
    if not any(isinstance(f, RedactTokens) for f in access.filters):
        access.addFilter(RedactTokens())
    return config


#: A participant's link token in a path (``/p/<token>...``).
_TOKEN_IN_PATH = re.compile(r"(/p/)[A-Za-z0-9_-]{16,}")


class RedactTokens(logging.Filter):
    """Replaces participant link tokens in the access log's request lines with ``<token>``: a
    token is the participant's whole credential."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(
                _TOKEN_IN_PATH.sub(r"\1<token>", arg) if isinstance(arg, str) else arg for arg in record.args
            )
        record.msg = _TOKEN_IN_PATH.sub(r"\1<token>", str(record.msg))
        return True
