"""Who is looking at the dashboard, and whether they may change anything."""

from __future__ import annotations

from fastapi import Request
from fastapi.responses import JSONResponse, RedirectResponse, Response
from starlette.requests import HTTPConnection

from server.api.deps import actor_of, cookie_user
from server.services import audit
from server.services._tx import committing
from server.storage.tables import Participant, User
from server.web.rendering import origin_allowed, read_form, render
from server.web.runtime import WebRuntime

TITLE = "teleop-study dashboard"
MAX_FORM_BYTES = 16 * 1024
CONTROL_ROLES = ("admin", "experimenter")


def runtime_of(connection: HTTPConnection) -> WebRuntime:
    return connection.app.state.web


def user_of(connection: HTTPConnection) -> User | None:
    """The logged-in account (the session cookie), or None."""
    return cookie_user(connection, runtime_of(connection).session_factory)


def login_redirect() -> Response:
    return RedirectResponse("/dashboard/login", status_code=303)


def forbidden(message: str = "your role may not do this") -> Response:
    return JSONResponse({"detail": message}, status_code=403)


def same_origin(connection: HTTPConnection) -> bool:
    return origin_allowed(connection, runtime_of(connection).settings.public_base_url)


async def read_dashboard_form(request: Request) -> dict[str, str]:
    return await read_form(request, max_bytes=MAX_FORM_BYTES, max_fields=50)


def control_user(request: Request) -> tuple[User | None, Response | None]:
    """The logged-in user allowed to change things, or the response refusing the request."""
    if not same_origin(request):
        return None, forbidden("cross-origin requests are refused")
    user = user_of(request)
    if user is None:
        return None, JSONResponse({"detail": "log in first"}, status_code=401)
    if user.role not in CONTROL_ROLES:
        return None, forbidden(f"role {user.role!r} may not do this; needs admin or experimenter")
    return user, None


def audit_live_action(request: Request, user: User, action: str, participant_id: int) -> None:
    """Record an experimenter's action on a participant's live session (``live.abort``,
    ``live.reset``) in the audit log, under the participant's study and pseudonymous code."""
    with runtime_of(request).session_factory() as db, committing(db):
        participant = db.get(Participant, participant_id)
        audit.record(
            db, actor=actor_of(user), action=f"live.{action}",
            study_id=participant.study_id if participant is not None else None,
            participant=participant.code if participant is not None else None,
        )


def page(name: str, user: User, **context) -> Response:
    return render(name, title=TITLE, user=user, **context)
