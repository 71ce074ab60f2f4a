"""The dashboard's login and logout (the API's accounts, tokens and session cookie)."""

from __future__ import annotations

import math

from fastapi import APIRouter, Request
from fastapi.responses import RedirectResponse, Response
from starlette.concurrency import run_in_threadpool

from server.api.deps import SESSION_COOKIE
from server.services import accounts
from server.services.errors import AuthenticationError, TooManyAttemptsError
from server.web.dashboard.access import TITLE, forbidden, read_dashboard_form, runtime_of, same_origin
from server.web.rendering import render

router = APIRouter(prefix="/dashboard", include_in_schema=False)


@router.get("/login")
def login_page(request: Request) -> Response:
    return render("dash_login.html", title=TITLE, error=None, username="")


@router.post("/login")
async def login(request: Request) -> Response:
    if not same_origin(request):
        return forbidden("cross-origin requests are refused")
    form = await read_dashboard_form(request)
    runtime = runtime_of(request)
    client = request.client.host if request.client else ""
    try:
        with runtime.session_factory() as db:
            user = await request.app.state.login_throttle.authenticate(
                db, username=form.get("username", ""), password=form.get("password", ""), client=client
            )
            token, _row = await run_in_threadpool(
                accounts.issue_token, db, user, ttl_s=runtime.settings.auth_token_ttl_s
            )
    except TooManyAttemptsError as exc:
        return render("dash_login.html", status_code=429, title=TITLE, username=form.get("username", ""),
                      error=f"Too many failed logins; try again in {math.ceil(exc.retry_after_s / 60)} minute(s).")
    except AuthenticationError:
        return render("dash_login.html", status_code=401, title=TITLE, username=form.get("username", ""), error="Wrong username or password.")
    response = RedirectResponse("/dashboard", status_code=303)
    response.set_cookie(
        SESSION_COOKIE, token, httponly=True, samesite="strict", path="/",
        secure=runtime.settings.cookie_secure,
        max_age=int(runtime.settings.auth_token_ttl_s),
    )
    return response


@router.post("/logout")
def logout(request: Request) -> Response:
    token = request.cookies.get(SESSION_COOKIE)
    if token and same_origin(request):
        with runtime_of(request).session_factory() as db:
            accounts.revoke_token(db, token)
    response = RedirectResponse("/dashboard/login", status_code=303)
    response.delete_cookie(SESSION_COOKIE, path="/")
    return response
