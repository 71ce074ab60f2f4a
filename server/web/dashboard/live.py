"""The dashboard's live view of a participant's session: a scene that only watches, the status, and
Abort and Reset, which act on a running trial only."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from server.live.contract import SessionHandle
from server.live.trial import LiveSessionError
from server.services.enrolment import plan_of
from server.web.dashboard.access import (
    audit_live_action,
    may_run,
    page,
    participant_access,
    runtime_of,
    same_origin,
    user_of,
)
from server.web.dashboard.wording import describe_key
from server.web.rendering import RowId, viewer_response

router = APIRouter(prefix="/dashboard", include_in_schema=False)


def _live_session(connection, participant_id: RowId) -> SessionHandle | None:
    binding = runtime_of(connection).binding(participant_id)
    return None if binding is None else binding.session


@router.get("/live/{participant_id}")
def live_page(participant_id: RowId, request: Request) -> Response:
    with runtime_of(request).session_factory() as db:
        user, participant, refused = participant_access(request, db, participant_id)
        if refused is not None:
            return refused
        code, study_name, simulated = participant.code, participant.study.name, bool(participant.simulated)
        can_control = may_run(db, user, participant.study)
    return page("dash_live.html", user, participant_id=participant_id, code=code, study=study_name,
                simulated=simulated,
                can_control=can_control,
                viewer_url=f"/dashboard/live/{participant_id}/viewer/?hideViserLogo",
                status_url=f"/dashboard/live/{participant_id}/status")


def session_status(session: SessionHandle) -> dict[str, Any]:
    """Everything the experimenter sees of a session: the HUD state, the real condition, the latest
    input and the loop's timing."""
    snapshot = session.snapshot()
    sample = session.input.sample()
    spec = session.spec
    timing = session.timing
    stream = session.stream_stats()
    return {
        **snapshot.to_json(),
        "map": spec.map if spec else None,
        "task": spec.task if spec else None,
        "input": {
            "axes": list(sample.axes), "trigger": sample.trigger, "mode": sample.mode, "reset": sample.reset,
            "start": sample.start,
            "age_s": None if sample.age_s is None else round(sample.age_s, 3),
            "watchdog": sample.watchdog, "watchdog_trips": session.input.watchdog_trips,
            "messages": session.input.messages,
        },
        "loop": {
            "ticks": timing.ticks, "missed": timing.missed,
            "real_time_factor": round(session.real_time_factor(), 4) if timing.ticks else None,
            "stream_ms": round(stream.mean_ms, 3) if stream.frames else None,
        },
        "last_error": session.last_error,
    }


@router.get("/live/{participant_id}/status")
def live_status(participant_id: RowId, request: Request) -> Response:
    if user_of(request) is None:
        return JSONResponse({"detail": "log in first"}, status_code=401)
    with runtime_of(request).session_factory() as db:
        _user, participant, refused = participant_access(request, db, participant_id)
        if refused is not None:
            return refused
        plan = plan_of(participant)
    session = _live_session(request, participant_id)
    if session is None:
        return JSONResponse({"state": "offline"})
    status = session_status(session)
    status["step"] = describe_key(plan, status.get("key"))
    return JSONResponse(status, headers={"Cache-Control": "no-store"})


@router.post("/live/{participant_id}/{action}")
def live_control(participant_id: RowId, action: str, request: Request) -> Response:
    with runtime_of(request).session_factory() as db:
        user, _participant, refused = participant_access(request, db, participant_id, control=True)
    if refused is not None:
        return refused
    session = _live_session(request, participant_id)
    if session is None:
        return JSONResponse({"detail": "the participant has no live session"}, status_code=409)
    try:
        if action == "abort":
            session.abort_trial()
        elif action == "reset":
            if not session.snapshot().running:
                return JSONResponse({"detail": "no trial is running"}, status_code=409)
            session.reset_episode()
        else:
            return JSONResponse({"detail": f"unknown action {action!r}; actions: abort, reset"}, status_code=404)
    except LiveSessionError as exc:
        return JSONResponse({"detail": str(exc)}, status_code=409)
    audit_live_action(request, user, action, participant_id)
    return JSONResponse({"ok": True, "action": action})


@router.get("/live/{participant_id}/viewer/")
def live_viewer_page(participant_id: RowId, request: Request) -> Response:
    with runtime_of(request).session_factory() as db:
        _user, _participant, refused = participant_access(request, db, participant_id)
    return refused if refused is not None else viewer_response(request)


@router.websocket("/live/{participant_id}/viewer")
async def live_viewer_socket(websocket: WebSocket, participant_id: RowId) -> None:
    if not same_origin(websocket):
        await websocket.close(code=1008)
        return
    allowed = await run_in_threadpool(_may_watch, websocket, participant_id)
    session = _live_session(websocket, participant_id)
    if not allowed or session is None:
        await websocket.close(code=1008)
        return
    await session.serve_viewer(websocket)


def _may_watch(websocket: WebSocket, participant_id: int) -> bool:
    with runtime_of(websocket).session_factory() as db:
        return participant_access(websocket, db, participant_id)[2] is None
