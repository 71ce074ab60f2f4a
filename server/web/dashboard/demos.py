"""The dashboard's demonstration recording: an experimenter drives a task and saves the episodes."""

from __future__ import annotations

from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import JSONResponse, RedirectResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.requests import HTTPConnection

from server.live.manager import SessionLimitError
from server.live.recording import DemoRecorder
from server.live.trial import LiveSessionError
from server.sim.tasks import task_names
from server.storage.tables import User
from server.web.dashboard.access import (
    CONTROL_ROLES,
    control_user,
    login_redirect,
    page,
    read_dashboard_form,
    runtime_of,
    same_origin,
    user_of,
)
from server.web.dashboard.live import session_status
from server.web.input_pump import pump_input
from server.web.rendering import viewer_response

router = APIRouter(prefix="/dashboard", include_in_schema=False)


def _demo(connection: HTTPConnection) -> DemoRecorder | None:
    user = user_of(connection)
    return None if user is None else runtime_of(connection).demos.get(user.username)


@router.get("/demos")
def demos_page(request: Request) -> Response:
    user = user_of(request)
    if user is None:
        return login_redirect()
    return _demos_page(request, user, saved=request.query_params.get("saved"))


def _demos_page(request: Request, user: User, *, saved: str | None = None, error: str | None = None,
                status_code: int = 200) -> Response:
    return page("dash_demos.html", user, status_code=status_code, tasks=task_names(), recorder=_demo(request),
                saved=saved, error=error, can_control=user.role in CONTROL_ROLES)


@router.post("/demos/start")
async def demos_start(request: Request) -> Response:
    user, refused = control_user(request)
    if refused is not None:
        return refused
    form = await read_dashboard_form(request)
    task = form.get("task", "")
    if task not in task_names():
        return JSONResponse({"detail": f"unknown task {task!r}; tasks: {', '.join(task_names())}"}, status_code=422)
    runtime = runtime_of(request)
    previous = runtime.demos.pop(user.username, None)
    if previous is not None:
        await run_in_threadpool(previous.close)
    try:
        runtime.demos[user.username] = await run_in_threadpool(
            DemoRecorder, runtime.manager, user.username, task, None
        )
    except SessionLimitError as exc:
        return JSONResponse({"detail": str(exc)}, status_code=503)
    return RedirectResponse("/dashboard/demos", status_code=303)


@router.post("/demos/save")
async def demos_save(request: Request) -> Response:
    user, refused = control_user(request)
    if refused is not None:
        return refused
    recorder = _demo(request)
    if recorder is None:
        return _demos_page(request, user, error="Start a demonstration run first.", status_code=409)
    try:
        out = await run_in_threadpool(recorder.save, runtime_of(request).settings.data_dir)
    except LiveSessionError as exc:
        return _demos_page(request, user, error=f"Nothing saved: {exc}. Drive at least one episode to its end "
                                                 "(success, the time limit, or Start again) first.", status_code=409)
    recorder.episodes = []
    return RedirectResponse(f"/dashboard/demos?saved={out}", status_code=303)


@router.post("/demos/stop")
async def demos_stop(request: Request) -> Response:
    user, refused = control_user(request)
    if refused is not None:
        return refused
    recorder = runtime_of(request).demos.pop(user.username, None)
    if recorder is not None:
        await run_in_threadpool(recorder.close)
    return RedirectResponse("/dashboard/demos", status_code=303)


@router.get("/demos/status")
def demos_status(request: Request) -> Response:
    recorder = _demo(request)
    if recorder is None:
        return JSONResponse({"state": "offline"}, status_code=404)
    status = session_status(recorder.session)
    status["episodes"] = len(recorder.episodes)
    status["successful"] = sum(1 for e in recorder.episodes if e.success)
    status["discarded"] = recorder.discarded
    return JSONResponse(status, headers={"Cache-Control": "no-store"})


@router.get("/demos/viewer/")
def demos_viewer_page(request: Request) -> Response:
    if _demo(request) is None:
        return login_redirect()
    return viewer_response(request)


@router.websocket("/demos/viewer")
async def demos_viewer_socket(websocket: WebSocket) -> None:
    if not same_origin(websocket):
        await websocket.close(code=1008)
        return
    recorder = await run_in_threadpool(_demo, websocket)
    if recorder is None:
        await websocket.close(code=1008)
        return
    await recorder.session.serve_viewer(websocket)


@router.websocket("/demos/input")
async def demos_input_socket(websocket: WebSocket) -> None:
    """The experimenter's controller while recording (same messages and pump as a participant's)."""
    if not same_origin(websocket):
        await websocket.close(code=1008)
        return
    user = await run_in_threadpool(user_of, websocket)
    recorder = await run_in_threadpool(_demo, websocket)
    if user is None or user.role not in CONTROL_ROLES or recorder is None:
        await websocket.close(code=1008)
        return
    await websocket.accept()
    session = recorder.session
    session.connect()
    try:
        await pump_input(websocket, session)
    finally:
        session.disconnect()
