"""Dependencies of the API routes, as ``Annotated`` aliases.

* ``SessionDep``: a database session for the request (closed afterwards; services commit).
* ``SettingsDep``: the app's :class:`~server.core.config.Settings`.
* ``CurrentUser``: the account of the ``Authorization: Bearer <token>`` header, or of the
  ``teleop_session`` cookie that ``POST /api/auth/login`` and the dashboard's login set (HttpOnly,
  SameSite=Strict); 401 without either. :func:`cookie_user` is the same lookup for the dashboard's
  pages and sockets, which answer a missing login with a redirect instead.
* ``AdminUser``, ``ExperimenterUser`` (admin or experimenter), ``ReaderUser`` (any role): 403 for
  other roles.
* ``StudyReader``, ``StudyRunner``, ``StudyOwner``: the :class:`StudyAccess` (account and study) of
  a route under ``/api/studies/{study_ref}``, for a member whose role in the study may read it, run
  it, or manage its members (:mod:`server.services.membership`; admins pass). A non-member gets the
  404 of a study that does not exist, a member with too small a role 403.
* ``ParticipantDep``: the participant whose link token is in the path; 404 for anything else, so a
  token reaches only its own participant's routes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Cookie, Depends, HTTPException, Path, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session
from starlette.requests import HTTPConnection

from server.core.config import Settings
from server.security import same_origin
from server.services import accounts, membership, studies
from server.services.enrolment import participant_by_token
from server.services.errors import AuthenticationError, NotFoundError
from server.storage.tables import Participant, Study, User


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_db(request: Request) -> Iterator[Session]:
    session = request.app.state.session_factory()
    try:
        yield session
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(get_db)]
SettingsDep = Annotated[Settings, Depends(get_settings)]

_bearer = HTTPBearer(auto_error=False, description="Login token from POST /api/auth/login")
BearerDep = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]


#: The cookie that carries a login token (set by both logins, the API's and the dashboard's).
SESSION_COOKIE = "teleop_session"


def login_token(
    credentials: BearerDep, cookie: Annotated[str | None, Cookie(alias=SESSION_COOKIE, include_in_schema=False)] = None
) -> str | None:
    """The login token of the request: the bearer header first, else the session cookie."""
    if credentials is not None:
        return credentials.credentials
    return cookie


LoginTokenDep = Annotated[str | None, Depends(login_token)]


#: Methods that change nothing; a cookie-authenticated request with any other needs its Origin.
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def get_current_user(
    request: Request, db: SessionDep, settings: SettingsDep, token: LoginTokenDep, credentials: BearerDep
) -> User:
    if token is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "not authenticated: log in first", headers={"WWW-Authenticate": "Bearer"}
        )
    if credentials is None and request.method not in SAFE_METHODS:
        # The session cookie rides along on any request the browser makes; a change it authorises
        # must come from this server's own pages (as the dashboard's forms are checked).
        origin = request.headers.get("origin")
        if origin is not None and not same_origin(origin, request.headers.get("host", ""), settings.public_base_url):
            raise HTTPException(status.HTTP_403_FORBIDDEN, "cross-origin requests are refused")
    try:
        return accounts.user_for_token(db, token)
    except AuthenticationError as exc:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, str(exc), headers={"WWW-Authenticate": "Bearer"}) from None


CurrentUser = Annotated[User, Depends(get_current_user)]


def cookie_user(connection: HTTPConnection, session_factory: Callable[[], Session]) -> User | None:
    """The account whose login token the session cookie carries, or None (no cookie, or a token
    that is unknown, expired or revoked). For pages and websockets, which cannot answer 401."""
    token = connection.cookies.get(SESSION_COOKIE)
    if not token:
        return None
    with session_factory() as db:
        try:
            return accounts.user_for_token(db, token)
        except AuthenticationError:
            return None


def require_roles(*roles: str) -> Callable[[User], User]:
    """A dependency that admits only accounts whose role is one of ``roles``."""

    def check(user: CurrentUser) -> User:
        if user.role not in roles:
            raise HTTPException(
                status.HTTP_403_FORBIDDEN, f"role {user.role!r} may not do this; needs one of: {', '.join(roles)}"
            )
        return user

    return check


AdminUser = Annotated[User, Depends(require_roles("admin"))]
ExperimenterUser = Annotated[User, Depends(require_roles("admin", "experimenter"))]
ReaderUser = Annotated[User, Depends(require_roles("admin", "experimenter", "analyst"))]


@dataclass(frozen=True)
class StudyAccess:
    """Who asks about which study (the account passed the membership check)."""

    user: User
    study: Study


def study_member(*roles: str) -> Callable[..., StudyAccess]:
    """A dependency that resolves the ``study_ref`` path parameter (an id or a name) and admits an
    account that is a member of that study with one of ``roles`` (see :mod:`server.services.membership`)."""

    def check(study_ref: Annotated[str, Path(max_length=64)], user: ReaderUser, db: SessionDep) -> StudyAccess:
        try:
            study = studies.get_study(db, study_ref)
        except NotFoundError:  # its message lists the known studies; a non-admin learns none
            study = None
        return StudyAccess(user, membership.check(db, user, study, roles, ref=study_ref))

    return check


StudyReader = Annotated[StudyAccess, Depends(study_member(*membership.READ_ROLES))]
StudyRunner = Annotated[StudyAccess, Depends(study_member(*membership.RUN_ROLES))]
StudyOwner = Annotated[StudyAccess, Depends(study_member(*membership.MANAGE_ROLES))]


def get_participant(db: SessionDep, token: Annotated[str, Path(min_length=16, max_length=128)]) -> Participant:
    return participant_by_token(db, token)


ParticipantDep = Annotated[Participant, Depends(get_participant)]


def actor_of(user: User) -> str:
    """The audit log's actor name of an account."""
    return f"user:{user.username}"
