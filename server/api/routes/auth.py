"""Login, logout and the current account."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response, status
from starlette.concurrency import run_in_threadpool

from server.api.deps import SESSION_COOKIE, CurrentUser, LoginTokenDep, SessionDep, SettingsDep
from server.api.schemas import LoginCreate, TokenPublic, UserPublic
from server.services import accounts

router = APIRouter(prefix="/api/auth", tags=["auth"])


@router.post(
    "/login",
    response_model=TokenPublic,
    responses={
        401: {"description": "Wrong username or password"},
        429: {"description": "Logins for this account from this address are paused (see Retry-After)"},
    },
)
async def login(
    body: LoginCreate, db: SessionDep, settings: SettingsDep, request: Request, response: Response
) -> TokenPublic:
    """Exchange a username and password for a bearer token (also set as an HttpOnly cookie).

    After 5 failed attempts for one account from one address within 15 minutes, further attempts
    are answered 429 (with ``Retry-After``) until the oldest failure is 15 minutes old. The route is
    async so that logins waiting for a password check hold no worker thread (see
    :meth:`~server.services.accounts.LoginThrottle.authenticate`)."""
    client = request.client.host if request.client else ""
    user = await request.app.state.login_throttle.authenticate(
        db, username=body.username, password=body.password, client=client
    )
    token, row = await run_in_threadpool(accounts.issue_token, db, user, ttl_s=settings.auth_token_ttl_s)
    response.set_cookie(
        SESSION_COOKIE, token, max_age=int(settings.auth_token_ttl_s), httponly=True, samesite="strict",
        secure=settings.cookie_secure, path="/",
    )
    return TokenPublic(access_token=token, expires_at=row.expires_at, role=user.role)


@router.post("/logout", status_code=status.HTTP_204_NO_CONTENT)
def logout(user: CurrentUser, db: SessionDep, token: LoginTokenDep, response: Response) -> None:
    """Revoke the token of this request and clear the session cookie."""
    if token is not None:
        accounts.revoke_token(db, token)
    response.delete_cookie(SESSION_COOKIE, path="/")


@router.get("/me", response_model=UserPublic)
def me(user: CurrentUser) -> UserPublic:
    return UserPublic.model_validate(user)
