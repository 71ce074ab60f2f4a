"""The experimenter dashboard under ``/dashboard``: studies, participants' progress, live sessions,
and demonstration recording.

Login uses the same accounts and tokens as the REST API; the browser keeps the token in an
``HttpOnly``, ``SameSite=Strict`` cookie, and every state-changing request must also carry this
server's ``Origin``. Any role may look; only admins and experimenters enrol, abort, reset or record.

* ``/dashboard`` lists the studies and the live sessions;
* ``/dashboard/studies/<id>`` lists a study's participants with their progress (and enrols more);
* ``/dashboard/live/<participant id>`` shows a running session read-only: the same scene (its own
  viewer connection, which sends nothing back), the HUD state with the real condition, the
  participant's latest input, and buttons to abort the trial or reset the scene;
* ``/dashboard/demos`` drives a task with ``cartesian_ms`` in the browser and saves the episodes
  with ``save_demos(source="browser")`` for ``teleop-study train``.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import time
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import JSONResponse, RedirectResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocketDisconnect

from server.errors import TeleopStudyError
from server.live.input import InputRejected, RateLimiter, parse_input
from server.live.manager import SessionLimitError
from server.live.proxy import relay_viewer
from server.live.session import LiveSessionError, TrialResult, TrialSpec
from server.services import accounts, enrolment, runs, studies
from server.services.errors import AuthenticationError, ConflictError, TooManyAttemptsError
from server.sim.demos import Episode, save_demos
from server.sim.tasks import get_task, task_names
from server.storage.models import Participant, Study, User
from server.web.participant import viewer_response
from server.web.rendering import RowId, origin_allowed, read_form, render
from server.web.runtime import WebRuntime

COOKIE = "teleop_dashboard"
DEMO_MAP = "cartesian_ms"
MAX_FORM_BYTES = 16 * 1024
CONTROL_ROLES = ("admin", "experimenter")

router = APIRouter(prefix="/dashboard", include_in_schema=False)


# ---- authentication ------------------------------------------------------------------------------


def _runtime(request) -> WebRuntime:
    return request.app.state.web


def _user(request) -> User | None:
    token = request.cookies.get(COOKIE)
    if not token:
        return None
    with _runtime(request).session_factory() as db:
        try:
            return accounts.user_for_token(db, token)
        except AuthenticationError:
            return None


def _login_redirect() -> Response:
    return RedirectResponse("/dashboard/login", status_code=303)


def _forbidden(message: str = "your role may not do this") -> Response:
    return JSONResponse({"detail": message}, status_code=403)


async def _form(request: Request) -> dict[str, str]:
    return await read_form(request, max_bytes=MAX_FORM_BYTES, max_fields=50)


def _control_user(request: Request) -> tuple[User | None, Response | None]:
    """The logged-in user allowed to change things, or the response refusing the request."""
    if not origin_allowed(request, _runtime(request).settings.public_base_url):
        return None, _forbidden("cross-origin requests are refused")
    user = _user(request)
    if user is None:
        return None, JSONResponse({"detail": "log in first"}, status_code=401)
    if user.role not in CONTROL_ROLES:
        return None, _forbidden(f"role {user.role!r} may not do this; needs admin or experimenter")
    return user, None


def _page(name: str, user: User, **context) -> Response:
    return render(name, title="teleop-study dashboard", user=user, **context)


@router.get("/login")
def login_page(request: Request) -> Response:
    return render("dash_login.html", title="teleop-study dashboard", error=None)


@router.post("/login")
async def login(request: Request) -> Response:
    if not origin_allowed(request, _runtime(request).settings.public_base_url):
        return _forbidden("cross-origin requests are refused")
    form = await _form(request)
    runtime = _runtime(request)

    client = request.client.host if request.client else ""

    def attempt() -> str | TooManyAttemptsError | None:
        with runtime.session_factory() as db:
            try:
                user = request.app.state.login_throttle.authenticate(
                    db, username=form.get("username", ""), password=form.get("password", ""), client=client
                )
            except TooManyAttemptsError as exc:
                return exc
            except AuthenticationError:
                return None
            token, _row = accounts.issue_token(db, user, ttl_s=runtime.settings.auth_token_ttl_s)
            return token

    token = await run_in_threadpool(attempt)
    if isinstance(token, TooManyAttemptsError):
        return render("dash_login.html", status_code=429, title="teleop-study dashboard",
                      error=f"Too many failed logins; try again in {math.ceil(token.retry_after_s / 60)} minute(s).")
    if token is None:
        return render("dash_login.html", status_code=401, title="teleop-study dashboard",
                      error="Wrong username or password.")
    response = RedirectResponse("/dashboard", status_code=303)
    response.set_cookie(
        COOKIE, token, httponly=True, samesite="strict", path="/",
        secure=runtime.settings.cookie_secure,
        max_age=int(runtime.settings.auth_token_ttl_s),
    )
    return response


@router.post("/logout")
def logout(request: Request) -> Response:
    token = request.cookies.get(COOKIE)
    if token and origin_allowed(request, _runtime(request).settings.public_base_url):
        with _runtime(request).session_factory() as db:
            accounts.revoke_token(db, token)
    response = RedirectResponse("/dashboard/login", status_code=303)
    response.delete_cookie(COOKIE, path="/")
    return response


# ---- overview pages ------------------------------------------------------------------------------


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
            "step": snapshot.get("key"),
            "state": snapshot.get("state"),
            "connected": snapshot.get("connected"),
            "time_left_s": snapshot.get("time_left_s"),
            "label": snapshot.get("label"),
            "map": spec.map if spec else None,
        })
    return rows


@router.get("")
def overview(request: Request) -> Response:
    user = _user(request)
    if user is None:
        return _login_redirect()
    runtime = _runtime(request)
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
    return _page("dash_overview.html", user, studies=rows, live=live,
                 capacity=runtime.manager.max_sessions, in_use=len(runtime.manager))


@router.get("/studies/{study_id}")
def study_page(study_id: RowId, request: Request) -> Response:
    user = _user(request)
    if user is None:
        return _login_redirect()
    runtime = _runtime(request)
    with runtime.session_factory() as db:
        study = db.get(Study, study_id)
        if study is None:
            return render("message.html", status_code=404, title="teleop-study dashboard",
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
                "live": snapshot.get("state") if snapshot else None,
                "connected": bool(snapshot and snapshot.get("connected")),
            })
        return _page("dash_study.html", user, study=study, participants=participants,
                     can_control=user.role in CONTROL_ROLES, links=None)


@router.post("/studies/{study_id}/enrol")
async def enrol(study_id: RowId, request: Request) -> Response:
    user, refused = _control_user(request)
    if refused is not None:
        return refused
    form = await _form(request)
    runtime = _runtime(request)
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
                return render("message.html", status_code=409, title="teleop-study dashboard",
                              heading="Cannot enrol", message=str(exc))
            links = "\n".join(f"{e.participant}\t{e.cohort}\t{e.link}" for e in created)
        return render("dash_links.html", title="teleop-study dashboard", user=user, study=study, links=links)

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


# ---- the live view -------------------------------------------------------------------------------


def _live_session(request, participant_id: RowId):
    binding = _runtime(request).binding(participant_id)
    return None if binding is None else binding.session


@router.get("/live/{participant_id}")
def live_page(participant_id: RowId, request: Request) -> Response:
    user = _user(request)
    if user is None:
        return _login_redirect()
    with _runtime(request).session_factory() as db:
        participant = db.get(Participant, participant_id)
        if participant is None:
            return render("message.html", status_code=404, title="teleop-study dashboard",
                          heading="No such participant", message="")
        code, study_name, simulated = participant.code, participant.study.name, bool(participant.simulated)
    return _page("dash_live.html", user, participant_id=participant_id, code=code, study=study_name,
                 simulated=simulated,
                 can_control=user.role in CONTROL_ROLES,
                 viewer_url=f"/dashboard/live/{participant_id}/viewer/?hideViserLogo",
                 status_url=f"/dashboard/live/{participant_id}/status")


def session_status(session) -> dict[str, Any]:
    """Everything the experimenter sees of a session: the HUD state, the real condition, the latest
    input and the loop's timing."""
    snapshot = session.snapshot()
    sample = session.input.sample()
    spec = session.spec
    timing = session.timing
    stream = session.stream_stats()
    return {
        **snapshot,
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
    if _user(request) is None:
        return JSONResponse({"detail": "log in first"}, status_code=401)
    session = _live_session(request, participant_id)
    if session is None:
        return JSONResponse({"state": "offline"})
    return JSONResponse(session_status(session), headers={"Cache-Control": "no-store"})


@router.post("/live/{participant_id}/{action}")
def live_control(participant_id: RowId, action: str, request: Request) -> Response:
    _user_row, refused = _control_user(request)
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
    return JSONResponse({"ok": True, "action": action})


@router.get("/live/{participant_id}/viewer/")
def live_viewer_page(participant_id: RowId, request: Request) -> Response:
    if _user(request) is None:
        return _login_redirect()
    return viewer_response(request)


@router.websocket("/live/{participant_id}/viewer")
async def live_viewer_socket(websocket: WebSocket, participant_id: RowId) -> None:
    if not origin_allowed(websocket, _runtime(websocket).settings.public_base_url):
        await websocket.close(code=1008)
        return
    user = await run_in_threadpool(_user, websocket)
    session = _live_session(websocket, participant_id)
    if user is None or session is None or session.viewer_port is None:
        await websocket.close(code=1008)
        return
    await relay_viewer(websocket, session.viewer_port)


# ---- demonstrations ------------------------------------------------------------------------------


class DemoRecorder:
    """One experimenter's demonstration run: a live session on a task with ``cartesian_ms`` and the
    episodes recorded so far (kept in memory until saved)."""

    def __init__(self, runtime: WebRuntime, username: str, task: str, robot: str | None) -> None:
        self.runtime = runtime
        self.username = username
        self.task = task
        self.robot = robot
        self.key = f"demo:{username}"
        self.episodes: list[Episode] = []
        self.discarded = 0
        self.number = 0  # episodes started, kept or not
        self.seed = int(time.time()) % 100_000
        self.session = runtime.manager.get_or_create(self.key, on_trial_end=self._on_end, start_button=True)
        self.session.load(self._spec())

    def _spec(self) -> TrialSpec:
        self.seed += 1
        self.number += 1
        return TrialSpec(key=f"demo.{self.number}", task=self.task, robot=self.robot,
                         map=DEMO_MAP, seed=self.seed, record_demo=True, time_limit_s=get_task(self.task).time_limit_s)

    def _on_end(self, result: TrialResult) -> None:
        demo = result.demo
        kept = (
            demo is not None and not result.interrupted and result.end_reason != "aborted"
            and len(demo["t"]) >= 50
            and not any(e["kind"].startswith("reset") for e in result.events)
        )
        next_spec = self._spec()
        self.session.load(next_spec)  # ready for the next episode before the count changes
        if kept:
            self.episodes.append(Episode(**demo, seed=result.spec.seed, success=result.success))
        else:
            self.discarded += 1

    def save(self, data_dir: Path) -> Path:
        if not self.episodes:
            raise LiveSessionError("no episodes recorded yet")
        scene = self.session.scene_info()
        if scene is None:
            raise LiveSessionError("the demonstration session has no scene loaded")
        stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        out = Path(data_dir) / "demos" / f"{self.task}-browser-{stamp}"
        save_demos(out, self.episodes, task=self.task, robot=scene.robot_name,
                   joint_names=scene.joint_names, tick_rate_hz=self.session.rate_hz, source="browser")
        return out

    def close(self) -> None:
        self.runtime.manager.destroy(self.key)


def _demo(request) -> DemoRecorder | None:
    recorders = getattr(_runtime(request), "demos", None)
    if recorders is None:
        _runtime(request).demos = recorders = {}
    user = _user(request)
    return None if user is None else recorders.get(user.username)


@router.get("/demos")
def demos_page(request: Request) -> Response:
    user = _user(request)
    if user is None:
        return _login_redirect()
    recorder = _demo(request)
    return _page("dash_demos.html", user, tasks=task_names(), recorder=recorder, saved=request.query_params.get("saved"),
                 can_control=user.role in CONTROL_ROLES)


@router.post("/demos/start")
async def demos_start(request: Request) -> Response:
    user, refused = _control_user(request)
    if refused is not None:
        return refused
    form = await _form(request)
    task = form.get("task", "")
    if task not in task_names():
        return JSONResponse({"detail": f"unknown task {task!r}; tasks: {', '.join(task_names())}"}, status_code=422)
    runtime = _runtime(request)
    recorders = getattr(runtime, "demos", None) or {}
    runtime.demos = recorders
    previous = recorders.pop(user.username, None)
    if previous is not None:
        await run_in_threadpool(previous.close)
    try:
        recorders[user.username] = await run_in_threadpool(DemoRecorder, runtime, user.username, task, None)
    except SessionLimitError as exc:
        return JSONResponse({"detail": str(exc)}, status_code=503)
    return RedirectResponse("/dashboard/demos", status_code=303)


@router.post("/demos/save")
async def demos_save(request: Request) -> Response:
    user, refused = _control_user(request)
    if refused is not None:
        return refused
    recorder = _demo(request)
    if recorder is None:
        return JSONResponse({"detail": "start a demonstration run first"}, status_code=409)
    try:
        out = await run_in_threadpool(recorder.save, _runtime(request).settings.data_dir)
    except LiveSessionError as exc:
        return JSONResponse({"detail": str(exc)}, status_code=409)
    recorder.episodes = []
    return RedirectResponse(f"/dashboard/demos?saved={out}", status_code=303)


@router.post("/demos/stop")
async def demos_stop(request: Request) -> Response:
    user, refused = _control_user(request)
    if refused is not None:
        return refused
    recorders = getattr(_runtime(request), "demos", None) or {}
    recorder = recorders.pop(user.username, None)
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
        return _login_redirect()
    return viewer_response(request)


@router.websocket("/demos/viewer")
async def demos_viewer_socket(websocket: WebSocket) -> None:
    if not origin_allowed(websocket, _runtime(websocket).settings.public_base_url):
        await websocket.close(code=1008)
        return
    recorder = await run_in_threadpool(_demo, websocket)
    if recorder is None or recorder.session.viewer_port is None:
        await websocket.close(code=1008)
        return
    await relay_viewer(websocket, recorder.session.viewer_port)


@router.websocket("/demos/input")
async def demos_input_socket(websocket: WebSocket) -> None:
    """The experimenter's controller while recording (same messages as a participant's)."""
    if not origin_allowed(websocket, _runtime(websocket).settings.public_base_url):
        await websocket.close(code=1008)
        return
    user = await run_in_threadpool(_user, websocket)
    recorder = await run_in_threadpool(_demo, websocket)
    if user is None or user.role not in CONTROL_ROLES or recorder is None:
        await websocket.close(code=1008)
        return
    await websocket.accept()
    session = recorder.session
    session.connect()
    limiter = RateLimiter(rate_hz=120.0, burst=40.0)
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
            raw = message.get("text") or message.get("bytes") or b""
            if not limiter.allow():
                continue
            try:
                session.input.submit(parse_input(raw).command())
            except InputRejected as exc:
                await websocket.send_text(json.dumps({"type": "rejected", "reason": str(exc)}))
    except WebSocketDisconnect:
        pass
    finally:
        session.disconnect()
