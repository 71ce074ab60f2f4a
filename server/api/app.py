"""The FastAPI application factory.

``create_app(settings)`` builds an app bound to its own engine (from ``settings``, or one passed in),
so tests and several servers in one process never share a database by accident. Errors the
services raise on purpose become JSON ``{"detail": message}`` responses with a fitting status.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy import Engine

from server import __version__
from server.api.limits import BodyLimit
from server.core.config import Settings
from server.kernel.errors import TeleopStudyError, UnknownNameError
from server.protocols import ProtocolError, SurveyAnswerError
from server.security import WeakPasswordError
from server.services import accounts
from server.services.errors import (
    AuthenticationError,
    ConflictError,
    NotFoundError,
    PermissionDeniedError,
    TooManyAttemptsError,
)
from server.storage.engine import make_engine, make_session_factory
from server.storage.ticks import TickBatchError

#: The app's websockets go without per-message deflate (uvicorn's ``ws_per_message_deflate``, as
#: ``serve``, the benchmarks and the web tests run it). A viewer frame (pick and place: 952 bytes of
#: float32 poses, 33 a second) deflates only to 536 bytes and costs the web server 71 µs to deflate,
#: and the browser to inflate, on this project's 2-core machine: 2.3 ms of the web server's CPU a
#: second per participant for 14 kB/s saved. The HUD status and input messages are a few hundred
#: bytes; the scene's geometry, sent once, 20 kB.
WS_PER_MESSAGE_DEFLATE = False


#: HTTP status of each error family; the first match in order wins.
ERROR_STATUS: tuple[tuple[type[Exception], int], ...] = (
    (TooManyAttemptsError, 429),
    (AuthenticationError, 401),
    (PermissionDeniedError, 403),
    (NotFoundError, 404),
    (UnknownNameError, 404),
    (ConflictError, 409),
    (ProtocolError, 422),
    (SurveyAnswerError, 422),
    (TickBatchError, 422),
    (WeakPasswordError, 422),
    (TeleopStudyError, 400),
)


def error_status(exc: Exception) -> int:
    for family, code in ERROR_STATUS:
        if isinstance(exc, family):
            return code
    return 500


def create_app(settings: Settings | None = None, *, engine: Engine | None = None) -> FastAPI:
    """Build the API app.

    Args:
        settings: Server settings; read from ``TELEOP_*`` environment variables when None.
        engine: Database engine to use; built from ``settings`` when None (and then disposed of when
            the app shuts down). The database must already be migrated (``teleop-study db upgrade``).
    """
    settings = settings or Settings()
    owns_engine = engine is None
    engine = engine or make_engine(settings.resolved_database_url, busy_timeout_ms=settings.sqlite_busy_timeout_ms)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        # --- live sessions (server.web): the session manager runs while the app does ---
        from server.web import web_lifespan

        async with web_lifespan(_app):
            yield
        # --- end live sessions ---
        if owns_engine:
            engine.dispose()

    app = FastAPI(
        title="teleop-study",
        version=__version__,
        description="Experimenter and participant API of the teleoperation user-study platform.",
        lifespan=lifespan,
        # /docs (Swagger UI from the package's own files) only in development, on loopback (see
        # server.core.config.decide_environment, and server.api.docs below).
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.session_factory = make_session_factory(engine)
    app.state.login_throttle = accounts.LoginThrottle()
    # Outside every route: no body larger than the cap is read, whatever the route or login.
    app.add_middleware(BodyLimit, max_bytes=settings.max_request_bytes)

    @app.exception_handler(RequestValidationError)
    async def _invalid_request(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own answer echoes each offending value ("input"), a password included.
        problems = [{k: v for k, v in error.items() if k not in ("input", "ctx", "url")} for error in exc.errors()]
        return JSONResponse(status_code=422, content={"detail": jsonable_encoder(problems)})

    @app.exception_handler(TeleopStudyError)
    async def _known_error(_request: Request, exc: TeleopStudyError) -> JSONResponse:
        if isinstance(exc, TooManyAttemptsError):
            headers = {"Retry-After": str(max(1, round(exc.retry_after_s)))}
        elif isinstance(exc, AuthenticationError):
            headers = {"WWW-Authenticate": "Bearer"}
        else:
            headers = None
        return JSONResponse(status_code=error_status(exc), content={"detail": str(exc)}, headers=headers)

    from server.api.routes import auth, health, participant, studies, users

    for module in (health, auth, users, studies, participant):
        app.include_router(module.router)
    if settings.environment == "development":
        from server.api.docs import docs_router

        app.include_router(docs_router(app.openapi_url, app.title))
    # --- participant pages and experimenter dashboard (server.web) ---
    from server.web import include_web

    include_web(app)
    # --- end participant pages and experimenter dashboard ---
    return app
