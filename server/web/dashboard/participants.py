"""A study's participants in the dashboard: enrolment, their links (shown once, with a copy
button), reissuing a link, withdrawing, and the data download.

Each form posts and redirects (303), so a reload never repeats what it did; new links wait in
:class:`~server.web.issued_links.IssuedLinks` for the page that shows them. The work is the same
services' as the API routes' (:mod:`server.services.enrolment`, :mod:`server.services.export`).
"""

from __future__ import annotations

import shutil

from fastapi import APIRouter, BackgroundTasks, Request
from fastapi.responses import FileResponse, RedirectResponse, Response
from starlette.concurrency import run_in_threadpool

from server.api.deps import actor_of
from server.kernel.errors import TeleopStudyError
from server.services import enrolment
from server.services.errors import ConflictError, NotFoundError
from server.services.export import export_zip
from server.storage.tables import Study, User
from server.web.dashboard.access import (
    TITLE,
    forbidden,
    page,
    same_origin,
    read_dashboard_form,
    runtime_of,
    study_access,
)
from server.web.issued_links import IssuedBatch, IssuedLink
from server.web.rendering import RowId, render

router = APIRouter(prefix="/dashboard/studies", include_in_schema=False)


def _refusal(heading: str, exc: Exception, status_code: int = 409) -> Response:
    return render("message.html", status_code=status_code, title=TITLE, heading=heading, message=str(exc))


def _show_links(request: Request, user: User, study: Study, links: list[IssuedLink], *, reissued: bool) -> Response:
    batch = IssuedBatch(username=user.username, study_id=study.id, links=tuple(links), reissued=reissued)
    batch_id = runtime_of(request).issued_links.put(batch)
    return RedirectResponse(f"/dashboard/studies/{study.id}/links/{batch_id}", status_code=303)


@router.post("/{study_id}/enrol")
async def enrol(study_id: RowId, request: Request) -> Response:
    form = await read_dashboard_form(request)
    runtime = runtime_of(request)
    try:
        n = int(form.get("n", "1"))
    except ValueError:
        n = 0

    def do() -> Response:
        with runtime.session_factory() as db:
            user, study, refused = study_access(request, db, study_id, control=True)
            if refused is not None:
                return refused
            try:
                created = enrolment.enroll(db, study, n, actor=actor_of(user), base_url=runtime.settings.base_url)
            except (ConflictError, TeleopStudyError) as exc:
                return _refusal("Cannot enrol", exc)
            links = [IssuedLink(e.participant, e.cohort, e.link) for e in created]
            return _show_links(request, user, study, links, reissued=False)

    return await run_in_threadpool(do)


@router.post("/{study_id}/test-run")
def test_run(study_id: RowId, request: Request) -> Response:
    """Start an experimenter's test run and open its participant pages (see
    :func:`~server.services.enrolment.enroll_test_run`)."""
    runtime = runtime_of(request)
    with runtime.session_factory() as db:
        user, study, refused = study_access(request, db, study_id, control=True)
        if refused is not None:
            return refused
        try:
            run = enrolment.enroll_test_run(db, study, actor=actor_of(user), base_url=runtime.settings.base_url)
        except TeleopStudyError as exc:
            return _refusal("Cannot start a test run", exc)
    return RedirectResponse(f"/p/{run.token}", status_code=303)


@router.get("/{study_id}/links/{batch_id}")
def issued_links(study_id: RowId, batch_id: str, request: Request) -> Response:
    runtime = runtime_of(request)
    with runtime.session_factory() as db:
        user, study, refused = study_access(request, db, study_id)
        if refused is not None:
            return refused
        batch = runtime.issued_links.get(batch_id, username=user.username, study_id=study.id)
        if batch is None:
            return render("message.html", status_code=404, title=TITLE, heading="These links are no longer shown",
                          message="New links are shown for 30 minutes to the account that issued them. "
                                  "Reissue a participant's link on the study page to get a new one.")
        return page("dash_links.html", user, study=study, batch=batch)


@router.post("/{study_id}/participants/{code}/{action}")
def participant_action(study_id: RowId, code: str, action: str, request: Request) -> Response:
    """``reissue`` a participant's link (the old one stops working) or ``withdraw`` them."""
    runtime = runtime_of(request)
    with runtime.session_factory() as db:
        user, study, refused = study_access(request, db, study_id, control=True)
        if refused is not None:
            return refused
        if action not in ("reissue", "withdraw"):
            return _refusal("Unknown action", ValueError(f"unknown action {action!r}; actions: reissue, withdraw"), 404)
        try:
            participant = enrolment.get_participant(db, study, code)
        except NotFoundError as exc:
            return _refusal("No such participant", exc, 404)
        if action == "withdraw":
            enrolment.withdraw(db, participant, actor=actor_of(user))
            runtime.release(participant.id)  # a withdrawn participant holds no live-session slot
            return RedirectResponse(f"/dashboard/studies/{study.id}", status_code=303)
        link = enrolment.reissue_link(db, participant, actor=actor_of(user), base_url=runtime.settings.base_url)
        return _show_links(request, user, study, [IssuedLink(participant.code, participant.cohort, link)],
                           reissued=True)


@router.post("/{study_id}/export")
async def download_data(study_id: RowId, request: Request, background: BackgroundTasks) -> Response:
    """The study's de-identified export as a zip (the same as ``POST /api/studies/<ref>/export``);
    the test runs only when the form's ``include_test_runs`` box is ticked."""
    if not same_origin(request):
        return forbidden("cross-origin requests are refused")
    include_test_runs = (await read_dashboard_form(request)).get("include_test_runs") == "yes"

    def do() -> Response:
        with runtime_of(request).session_factory() as db:
            user, study, refused = study_access(request, db, study_id)
            if refused is not None:
                return refused
            archive = export_zip(db, study, actor=actor_of(user), include_test_runs=include_test_runs)
        background.add_task(shutil.rmtree, archive.parent, ignore_errors=True)
        return FileResponse(archive, media_type="application/zip", filename=archive.name)

    return await run_in_threadpool(do)
