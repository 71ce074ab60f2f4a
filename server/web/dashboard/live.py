"""The dashboard's live view of a participant's session (read-only scene, status, abort and reset)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from server.live.contract import SessionHandle
from server.live.proxy import relay_viewer
from server.live.trial import LiveSessionError
from server.storage.tables import Participant
from server.web.dashboard.access import (
    CONTROL_ROLES,
    TITLE,
    audit_live_action,
    control_user,
    login_redirect,
    page,
    runtime_of,
    same_origin,
    user_of,
)
from server.web.rendering import RowId, render, viewer_response

router = APIRouter(prefix="/dashboard", include_in_schema=False)


def _live_session(connection, participant_id: RowId) -> SessionHandle | None:
    binding = runtime_of(connection).binding(participant_id)
    return None if binding is None else binding.session


@router.get("/live/{participant_id}")
def live_page(participant_id: RowId, request: Request) -> Response:
    user = user_of(request)
    if user is None:
        return login_redirect()
    with runtime_of(request).session_factory() as db:
        participant = db.get(Participant, participant_id)
        if participant is None:
            return render("message.html", status_code=404, title=TITLE,
                          heading="No such participant", message="")
        code, study_name, simulated = participant.code, participant.study.name, bool(participant.simulated)
    return page("dash_live.html", user, participant_id=participant_id, code=code, study=study_name,
                simulated=simulated,
                can_control=user.role in CONTROL_ROLES,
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
    session = _live_session(request, participant_id)
    if session is None:
        return JSONResponse({"state": "offline"})
    return JSONResponse(session_status(session), headers={"Cache-Control": "no-store"})


@router.post("/live/{participant_id}/{action}")
def live_control(participant_id: RowId, action: str, request: Request) -> Response:
    user, refused = control_user(request)
    if refused is not None:
        return refused
    session = _live_session(request, participant_id)
    if session is None:
        return JSONResponse({"detail": "the participant has no live session"}, status_code=409)
    try:
        if action == "abort":
            session.abort_trial()
        elif action == "reset":
            session.reset_episode()
        else:
            return JSONResponse({"detail": f"unknown action {action!r}; actions: abort, reset"}, status_code=404)
    except LiveSessionError as exc:
        return JSONResponse({"detail": str(exc)}, status_code=409)
    audit_live_action(request, user, action, participant_id)
    return JSONResponse({"ok": True, "action": action})


@router.get("/live/{participant_id}/viewer/")
def live_viewer_page(participant_id: RowId, request: Request) -> Response:
    if user_of(request) is None:
        return login_redirect()
    return viewer_response(request)


@router.websocket("/live/{participant_id}/viewer")
async def live_viewer_socket(websocket: WebSocket, participant_id: RowId) -> None:
    if not same_origin(websocket):
        await websocket.close(code=1008)
        return
    user = await run_in_threadpool(user_of, websocket)
    session = _live_session(websocket, participant_id)
    if user is None or session is None or session.viewer_port is None:
        await websocket.close(code=1008)
        return
    await relay_viewer(websocket, session.viewer_port)
