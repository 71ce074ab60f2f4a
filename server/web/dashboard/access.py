"""Who is looking at the dashboard, and whether they may change anything."""

from __future__ import annotations

from typing import Literal

from fastapi import Request
from fastapi.responses import JSONResponse, RedirectResponse, Response
from sqlalchemy.orm import Session
from starlette.requests import HTTPConnection

from server.api.deps import actor_of, cookie_user
from server.services import audit, membership
from server.services._tx import committing
from server.services.errors import NotFoundError, PermissionDeniedError
from server.storage.tables import Participant, Study, User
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


def control_user(request: HTTPConnection) -> tuple[User | None, Response | None]:
    """The logged-in user allowed to change things, or the response refusing the request."""
    if not same_origin(request):
        return None, forbidden("cross-origin requests are refused")
    user = user_of(request)
    if user is None:
        return None, JSONResponse({"detail": "log in first"}, status_code=401)
    if user.role not in CONTROL_ROLES:
        return None, forbidden(f"role {user.role!r} may not do this; needs admin or experimenter")
    return user, None


def control_page_user(request: Request) -> tuple[User | None, Response | None]:
    """For pages only admins and experimenters may open: the user, or the login redirect / a 403."""
    user = user_of(request)
    if user is None:
        return None, login_redirect()
    if user.role not in CONTROL_ROLES:
        return None, render("message.html", status_code=403, title=TITLE, heading="Not for your role",
                            message=f"Role {user.role!r} may not open this page; it needs admin or experimenter.")
    return user, None


def may_run(db: Session, user: User, study: Study) -> bool:
    """Whether the page shows ``user`` the controls that run ``study`` (enrol, abort, reset, ...)."""
    return user.role in CONTROL_ROLES and membership.may(db, user, study, membership.RUN_ROLES)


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


Need = Literal["read", "run", "manage"]
_NEEDED_ROLES: dict[str, tuple[str, ...]] = {
    "read": membership.READ_ROLES, "run": membership.RUN_ROLES, "manage": membership.MANAGE_ROLES,
}


def study_access(
    request: HTTPConnection, db: Session, study_id: int, *, control: bool = False, need: Need | None = None
) -> tuple[User | None, Study | None, Response | None]:
    """The one gate of every route that takes a study id: (user, study, None) when the request may
    ``need`` the study (read it, run it, or manage its members; default: run it for ``control``
    requests, else read it), else (None, None, the response refusing it). See
    :mod:`server.services.membership` for who may do what.

    ``control`` marks a change (a posted form): it must come from this server's pages, and one
    without a login is answered 401 (see :func:`control_user`); a page asked for without a login is
    sent to the login page.
    """
    user, refused = _who(request, control)
    if refused is not None:
        return None, None, refused
    return _study_gate(db, user, db.get(Study, study_id), study_id, _NEEDED_ROLES[need or _default_need(control)])


def participant_access(
    request: HTTPConnection, db: Session, participant_id: int, *, control: bool = False
) -> tuple[User | None, Participant | None, Response | None]:
    """The gate of every route that takes a participant id: the participant's study passes the same
    gate as in :func:`study_access` (a participant of a study the user is not a member of does not
    exist for them)."""
    user, refused = _who(request, control)
    if refused is not None:
        return None, None, refused
    participant = db.get(Participant, participant_id)
    if participant is not None:
        roles = _NEEDED_ROLES[_default_need(control)]
        _user, _study, refused = _study_gate(db, user, participant.study, participant.study_id, roles)
        if refused is None:
            return user, participant, None
        if refused.status_code != 404:
            return None, None, refused
    return None, None, render("message.html", status_code=404, title=TITLE, heading="No such participant",
                              message=f"There is no participant {participant_id}.")


def _default_need(control: bool) -> Need:
    return "run" if control else "read"


def _who(request: HTTPConnection, control: bool) -> tuple[User | None, Response | None]:
    if control:
        return control_user(request)
    user = user_of(request)
    return (user, None) if user is not None else (None, login_redirect())


def _study_gate(
    db: Session, user: User, study: Study | None, study_id: int, roles: tuple[str, ...]
) -> tuple[User | None, Study | None, Response | None]:
    """Whether ``user`` may reach ``study`` (study ``study_id``, None when there is none) with one of
    the study ``roles``: a study they are not a member of is answered as one that does not exist."""
    try:
        membership.check(db, user, study, roles, ref=study_id)
    except NotFoundError:
        return None, None, render("message.html", status_code=404, title=TITLE,
                                  heading="No such study", message=f"There is no study {study_id}.")
    except PermissionDeniedError as exc:
        return None, None, render("message.html", status_code=403, title=TITLE,
                                  heading="Not for your role", message=str(exc) + ".")
    return user, study, None
