"""The dashboard's overview (studies and live sessions) and each study's participants."""

from __future__ import annotations

import datetime as dt
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response

from server.services import membership, runs
from server.services.enrolment import plan_of
from server.storage.tables import MEMBER_ROLES, Participant, User
from server.web.dashboard.access import (
    login_redirect,
    may_run,
    page,
    runtime_of,
    study_access,
    user_of,
)
from server.web.dashboard.wording import describe_key, describe_step, seconds
from server.web.rendering import RowId, render
from server.web.runtime import WebRuntime

router = APIRouter(prefix="/dashboard", include_in_schema=False)


def _live_rows(runtime: WebRuntime, db, user: User) -> list[dict[str, Any]]:
    """The running sessions of the studies ``user`` is a member of."""
    visible = {study.id for study in membership.visible_studies(db, user)}
    rows = []
    for participant_id in list(runtime.bindings):
        binding = runtime.binding(participant_id)  # None once the session is gone
        if binding is None:
            continue
        snapshot = binding.session.snapshot()
        participant = db.get(Participant, participant_id)
        if participant is None or participant.study_id not in visible:
            continue
        spec = binding.session.spec
        rows.append({
            "participant_id": participant_id,
            "code": participant.code,
            "simulated": bool(participant.simulated),
            "test_run": participant.test_run,
            "study": participant.study.name,
            "step": describe_key(plan_of(participant), snapshot.key),
            "state": snapshot.state,
            "connected": snapshot.connected,
            "time_left": seconds(snapshot.time_left_s),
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
        for study in membership.visible_studies(db, user):
            participants = list(db.query(Participant).filter(Participant.study_id == study.id,
                                                             Participant.test_run.is_(False)))
            rows.append({
                "id": study.id, "name": study.name, "title": study.title, "enrolment": study.enrolment,
                "participants": len(participants),
                "completed": sum(1 for p in participants if p.status == "completed"),
                "active": sum(1 for p in participants if p.status == "active"),
            })
        sessions = _sessions(runtime, db, user)
    return page("dash_overview.html", user, studies=rows, **sessions)


def _sessions(runtime: WebRuntime, db, user: User) -> dict[str, Any]:
    return {"live": _live_rows(runtime, db, user), "capacity": runtime.manager.max_sessions, "in_use": len(runtime.manager)}


@router.get("/sessions")
def sessions_monitor(request: Request) -> Response:
    """The live sessions table alone: the overview's monitor reloads it every few seconds."""
    user = user_of(request)
    if user is None:
        return JSONResponse({"detail": "log in first"}, status_code=401)
    runtime = runtime_of(request)
    with runtime.session_factory() as db:
        return render("dash_sessions.html", **_sessions(runtime, db, user))


@router.get("/studies/{study_id}")
def study_page(study_id: RowId, request: Request) -> Response:
    runtime = runtime_of(request)
    with runtime.session_factory() as db:
        user, study, refused = study_access(request, db, study_id)
        if refused is not None:
            return refused
        participants = []
        for participant in db.query(Participant).filter(Participant.study_id == study.id).order_by(Participant.id):
            progress = runs.progress(db, participant)
            binding = runtime.binding(participant.id)
            snapshot = binding.session.snapshot() if binding is not None else None
            participants.append({
                "id": participant.id, "code": participant.code, "cohort": participant.cohort,
                "test_run": participant.test_run,
                "sequence": participant.sequence, "status": participant.status,
                "done": len(progress.done), "total": progress.total,
                "next": describe_step(progress.next_step),
                "last_seen": _ago(participant.last_seen_at),
                "live": snapshot.state if snapshot else None,
                "connected": bool(snapshot and snapshot.connected),
            })
        return page("dash_study.html", user, study=study, participants=participants,
                    can_control=may_run(db, user, study),
                    can_manage=membership.may(db, user, study, membership.MANAGE_ROLES),
                    members=membership.members(db, study), member_roles=MEMBER_ROLES)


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
