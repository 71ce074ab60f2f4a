"""The dashboard's overview (studies and live sessions) and each study's participants."""

from __future__ import annotations

import datetime as dt
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from server.kernel.errors import TeleopStudyError
from server.services import enrolment, runs, studies
from server.services.errors import ConflictError
from server.storage.tables import Participant, Study
from server.web.dashboard.access import (
    CONTROL_ROLES,
    TITLE,
    control_user,
    login_redirect,
    page,
    read_dashboard_form,
    runtime_of,
    user_of,
)
from server.web.rendering import RowId, render
from server.web.runtime import WebRuntime

router = APIRouter(prefix="/dashboard", include_in_schema=False)


def _live_rows(runtime: WebRuntime, db) -> list[dict[str, Any]]:
    rows = []
    for participant_id, binding in list(runtime.bindings.items()):
        snapshot = binding.session.snapshot()
        participant = db.get(Participant, participant_id)
        if participant is None:
            continue
        spec = binding.session.spec
        rows.append({
            "participant_id": participant_id,
            "code": participant.code,
            "simulated": bool(participant.simulated),
            "study": participant.study.name,
            "step": snapshot.key,
            "state": snapshot.state,
            "connected": snapshot.connected,
            "time_left_s": snapshot.time_left_s,
            "label": snapshot.label,
            "map": spec.map if spec else None,
        })
    return rows


@router.get("")
def overview(request: Request) -> Response:
    user = user_of(request)
    if user is None:
        return login_redirect()
    runtime = runtime_of(request)
    with runtime.session_factory() as db:
        rows = []
        for study in studies.list_studies(db):
            participants = list(db.query(Participant).filter(Participant.study_id == study.id))
            rows.append({
                "id": study.id, "name": study.name, "title": study.title, "enrolment": study.enrolment,
                "participants": len(participants),
                "completed": sum(1 for p in participants if p.status == "completed"),
                "active": sum(1 for p in participants if p.status == "active"),
            })
        live = _live_rows(runtime, db)
    return page("dash_overview.html", user, studies=rows, live=live,
                capacity=runtime.manager.max_sessions, in_use=len(runtime.manager))


@router.get("/studies/{study_id}")
def study_page(study_id: RowId, request: Request) -> Response:
    user = user_of(request)
    if user is None:
        return login_redirect()
    runtime = runtime_of(request)
    with runtime.session_factory() as db:
        study = db.get(Study, study_id)
        if study is None:
            return render("message.html", status_code=404, title=TITLE,
                          heading="No such study", message=f"There is no study {study_id}.")
        participants = []
        for participant in db.query(Participant).filter(Participant.study_id == study.id).order_by(Participant.id):
            progress = runs.progress(db, participant)
            binding = runtime.binding(participant.id)
            snapshot = binding.session.snapshot() if binding is not None else None
            participants.append({
                "id": participant.id, "code": participant.code, "cohort": participant.cohort,
                "sequence": participant.sequence, "status": participant.status,
                "done": len(progress.done), "total": progress.total,
                "next": progress.next_step.key if progress.next_step else "finished",
                "last_seen": _ago(participant.last_seen_at),
                "live": snapshot.state if snapshot else None,
                "connected": bool(snapshot and snapshot.connected),
            })
        return page("dash_study.html", user, study=study, participants=participants,
                    can_control=user.role in CONTROL_ROLES, links=None)


@router.post("/studies/{study_id}/enrol")
async def enrol(study_id: RowId, request: Request) -> Response:
    user, refused = control_user(request)
    if refused is not None:
        return refused
    form = await read_dashboard_form(request)
    runtime = runtime_of(request)
    try:
        n = int(form.get("n", "1"))
    except ValueError:
        n = 0

    def do() -> Response:
        with runtime.session_factory() as db:
            study = db.get(Study, study_id)
            if study is None:
                return JSONResponse({"detail": f"no study {study_id}"}, status_code=404)
            try:
                created = enrolment.enroll(db, study, n, actor=f"user:{user.username}",
                                           base_url=runtime.settings.base_url)
            except (ConflictError, TeleopStudyError) as exc:
                return render("message.html", status_code=409, title=TITLE,
                              heading="Cannot enrol", message=str(exc))
            links = "\n".join(f"{e.participant}\t{e.cohort}\t{e.link}" for e in created)
        return render("dash_links.html", title=TITLE, user=user, study=study, links=links)

    return await run_in_threadpool(do)


def _ago(moment: dt.datetime | None) -> str:
    if moment is None:
        return "never"
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=dt.timezone.utc)
    seconds = (dt.datetime.now(dt.timezone.utc) - moment).total_seconds()
    if seconds < 90:
        return f"{int(seconds)} s ago"
    if seconds < 5400:
        return f"{int(seconds // 60)} min ago"
    return moment.strftime("%Y-%m-%d %H:%M UTC")
