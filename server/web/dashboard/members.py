"""A study's members in the dashboard: owners (and admins) add accounts, change their role in the
study, or remove them, from the study page (:mod:`server.services.membership`; each change is in
the audit log)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import RedirectResponse, Response
from starlette.concurrency import run_in_threadpool

from server.api.deps import actor_of
from server.services import membership
from server.services.errors import ConflictError, NotFoundError
from server.web.dashboard.access import TITLE, read_dashboard_form, runtime_of, study_access
from server.web.rendering import RowId, render

router = APIRouter(prefix="/dashboard/studies", include_in_schema=False)


@router.post("/{study_id}/members")
async def change_member(study_id: RowId, request: Request) -> Response:
    """Form fields: ``username``, and ``role`` (add or change) or ``remove=yes``."""
    form = await read_dashboard_form(request)

    def do() -> Response:
        with runtime_of(request).session_factory() as db:
            user, study, refused = study_access(request, db, study_id, control=True, need="manage")
            if refused is not None:
                return refused
            username, actor = form.get("username", "").strip(), actor_of(user)
            try:
                if form.get("remove") == "yes":
                    membership.remove_member(db, study, username=username, actor=actor)
                else:
                    membership.set_member(db, study, username=username, role=form.get("role", ""), actor=actor)
            except (ConflictError, NotFoundError) as exc:
                return render("message.html", status_code=409 if isinstance(exc, ConflictError) else 404,
                              title=TITLE, heading="The members did not change", message=str(exc))
            return RedirectResponse(f"/dashboard/studies/{study.id}#members", status_code=303)

    return await run_in_threadpool(do)
