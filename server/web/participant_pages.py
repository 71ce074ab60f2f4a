"""The participant's pages, input websocket and scene viewer, all under ``/p/<token>``.

``GET /p/<token>`` always shows the participant's first unfinished step (consent, instructions, a
trial, a survey, or the final page), so reopening the link after a crash or a closed tab resumes
where they were, and no step can be skipped or redone: the forms post to the step's own route, and
the run services refuse anything but the next step.

A trial page holds the scene (viser's client, served under ``/p/<token>/viewer/`` and proxied to the
session's loopback-only viser server) and streams the controller over ``/p/<token>/input``:

* browser → server: :class:`~server.live.input.InputMessage` JSON, validated, size-capped and
  rate-limited by the input pump (:mod:`server.web.input_pump`, which also owns the start button);
  the ``Origin`` header must be this server's;
* server → browser: ``{"type": "status", "status": {...}}`` about ten times a second (time left,
  mode label, subtasks, the trial's state and how it ended), with neutral labels only.

Every route answers an unknown token with the same 404, so a token reaches only its own pages.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import math
from collections.abc import Callable
import re
from typing import Any

from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocketState

from server.kernel.errors import TeleopStudyError
from server.live.manager import SessionLimitError
from server.live.snapshot import SessionSnapshot
from server.protocols import SurveyAnswerError, get_instrument
from server.services import participation as flow  # the participant-flow use cases
from server.services import runs, system_check
from server.services.errors import ConflictError, NotFoundError
from server.sim.tasks import get_task
from server.storage.tables import Participant
from server.web.input_pump import pump_input
from server.web.rendering import origin_allowed, read_form, render, static_response, viewer_response
from server.web.runtime import ParticipantBinding, WebRuntime, participant_session_key
from server.web.viewer_origin import page_origin, viewer_framers, viewer_origin

log = logging.getLogger(__name__)

MAX_FORM_BYTES = 64 * 1024
STATUS_INTERVAL_S = 0.1
#: The snapshot fields the participant's HUD may see (neutral labels and progress only).
HUD_FIELDS = ("state", "label", "connected", "time_left_s", "time_limit_s", "mode", "n_modes",
              "mode_label", "subtasks", "allow_reset", "key")
#: The fields of how the last attempt ended that the HUD may see.
HUD_END_FIELDS = ("key", "reason", "interrupted", "interruption", "success", "saved", "error")

#: viser's client options (URL parameters).
VIEWER_QUERY = "hideViserLogo"

router = APIRouter(include_in_schema=False)


def _runtime(request_or_socket) -> WebRuntime:
    return request_or_socket.app.state.web


def _base(token: str) -> str:
    return f"/p/{token}"


def _not_found() -> Response:
    return render(
        "message.html", status_code=404, title="Study", heading="This link is not valid",
        message="Please check that you copied the whole link you were given.",
    )


def _load(runtime: WebRuntime, token: str) -> tuple[Any, flow.ParticipantView] | None:
    db = runtime.session_factory()
    try:
        participant = flow.resolve_participant(db, token)
    except NotFoundError:
        db.close()
        return None
    return db, flow.participant_view(db, participant)


def _common(view: flow.ParticipantView, token: str) -> dict[str, Any]:
    return {
        "title": view.protocol.title,
        "step_number": view.step_number,
        "total": view.total,
        "base": _base(token),
    }


# ---- pages ---------------------------------------------------------------------------------------


@router.get("/favicon.ico")
def favicon() -> Response:
    return Response(status_code=204)


@router.get("/static/web/{name}")
def static_file(name: str) -> Response:
    return static_response(name)


@router.get("/p/{token}")
def participant_page(token: str, request: Request) -> Response:
    """The participant's first unfinished step."""
    runtime = _runtime(request)
    loaded = _load(runtime, token)
    if loaded is None:
        return _not_found()
    db, view = loaded
    try:
        if view.participant.status == "withdrawn":
            return render("message.html", title=view.protocol.title, heading="Thank you",
                          message="Your participation has ended. You can close this page.")
        runs.touch(db, view.participant)
        if _needs_system_check(view):
            return render("check.html", online=view.protocol.online, **_common(view, token))
        return _render_step(view, token, viewer=viewer_origin(runtime.settings, page_origin(request)))
    finally:
        db.close()


def _needs_system_check(view: flow.ParticipantView) -> bool:
    """A protocol with an ``online:`` block checks the computer before consent, until it passes."""
    step = view.step
    return (view.protocol.online is not None and step is not None and step.kind == "consent"
            and not system_check.passed(view.participant))


def _render_step(view: flow.ParticipantView, token: str, *, viewer: str | None = None, **extra) -> Response:
    """The page of the participant's current step; ``viewer`` is the origin a trial page loads its
    scene viewer from (this server's own when None)."""
    step = view.step
    common = _common(view, token)
    if step is None:
        online = view.protocol.online
        return render("done.html", completion_url=view.protocol.completion_url,
                      completion_code=online.completion_code if online else None, **common)
    if step.kind == "consent":
        online = view.protocol.online
        return render("consent.html", consent=view.protocol.consent,
                      duration_min=online.estimated_duration_min if online else None,
                      idempotency_key=flow.new_idempotency_key(), error=extra.get("error"), **common)
    if step.kind == "instructions":
        return render("instructions.html", instructions=view.protocol.instructions,
                      idempotency_key=flow.new_idempotency_key(), **common)
    if step.kind == "survey":
        return _render_survey(view, token, **extra)
    return _render_trial(view, token, viewer=viewer or "")


def _render_trial(view: flow.ParticipantView, token: str, *, viewer: str) -> Response:
    """The trial page; its scene viewer comes from the origin ``viewer``."""
    step = view.step
    task = get_task(step.task)
    block = view.block()
    limit = float(step.time_limit_s or task.time_limit_s)
    minutes, seconds = divmod(int(math.ceil(limit)), 60)
    return render(
        "trial.html",
        frame_origin=viewer,
        viewer_origin=viewer,
        heading=view.trial_heading(),
        task_description=task.description,
        block_instructions=_block_instructions(view, task.description),
        time_limit=f"{minutes}:{seconds:02d}",
        subtasks=list(task.subtask_names),
        multi_mode=bool(step.n_modes and step.n_modes > 1),
        allow_reset=bool(step.allow_reset) if step.allow_reset is not None else True,
        input_url=f"{_base(token)}/input",
        viewer_url=f"{viewer}{_base(token)}/viewer/?{VIEWER_QUERY}",
        **_common(view, token),
    )


def _words(text: str) -> set[str]:
    return set(re.findall(r"[a-z0-9]+", text.lower()))


def _block_instructions(view: flow.ParticipantView, task_description: str) -> str:
    """The block's instructions on its first trial, unless they only repeat the task line (every
    word of them is in it)."""
    block = view.block()
    if block is None or not view.first_of_block() or not block.instructions:
        return ""
    if _words(block.instructions) <= _words(task_description):
        return ""
    return block.instructions


def _render_survey(view: flow.ParticipantView, token: str, *, values=None, errors=(), missing=(), status_code=200):
    step = view.step
    instrument = get_instrument(step.instrument)
    return render(
        "survey.html",
        status_code=status_code,
        instrument=instrument,
        kind=instrument.page,
        label=step.label or "",
        step_key=step.key,
        idempotency_key=flow.new_idempotency_key(),
        values=dict(values or {}),
        errors=list(errors),
        missing=set(missing),
        subscale_titles={item.name: item.choice_label for item in instrument.items},
        **_common(view, token),
    )


async def _form(request: Request) -> dict[str, str]:
    return await read_form(request, max_bytes=MAX_FORM_BYTES, max_fields=200)


def _redirect(token: str) -> Response:
    return RedirectResponse(_base(token), status_code=303)


def _check_post(request: Request) -> Response | None:
    if not origin_allowed(request, _runtime(request).settings.public_base_url):
        return Response("cross-origin form posts are refused", status_code=403)
    return None


async def _handle_post(token: str, request: Request, handle) -> Response:
    """A participant form post: the origin check, the form, then ``handle(db, view, form)`` in a
    worker thread with the participant's view (an unknown token gets the 404 page)."""
    refused = _check_post(request)
    if refused is not None:
        return refused
    form = await _form(request)
    runtime = _runtime(request)

    def run() -> Response:
        loaded = _load(runtime, token)
        if loaded is None:
            return _not_found()
        db, view = loaded
        try:
            return handle(db, view, form)
        finally:
            db.close()

    return await run_in_threadpool(run)


@router.post("/p/{token}/check")
async def post_system_check(token: str, request: Request) -> Response:
    """The check page's measurements: stored with the verdict; a pass goes on to consent, a
    failure gets a page that says why."""

    def handle(db, view: flow.ParticipantView, form: dict[str, str]) -> Response:
        if not _needs_system_check(view):
            return _redirect(token)
        try:
            report = system_check.parse_report(form)
        except system_check.SystemCheckError as exc:
            return Response(str(exc), status_code=422, media_type="text/plain")
        result = system_check.record(db, view.participant, view.protocol.online, report)
        if result["passed"]:
            return _redirect(token)
        return render("check_failed.html", reasons=result["reasons"], **_common(view, token))

    return await _handle_post(token, request, handle)


@router.post("/p/{token}/consent")
async def post_consent(token: str, request: Request) -> Response:
    return await _post_page_step(token, request, "consent")


@router.post("/p/{token}/instructions")
async def post_instructions(token: str, request: Request) -> Response:
    return await _post_page_step(token, request, "instructions")


async def _post_page_step(token: str, request: Request, kind: str) -> Response:
    return await _post_step(token, request, kind, _complete_page_step)


async def _post_step(token: str, request: Request, kind: str, act: Callable[..., Response]) -> Response:
    """A participant's form post for the current step of ``kind``: refused when cross-origin, a
    redirect to the current step when stale or repeated, else ``act(db, view, step, form)``."""
    def handle(db, view: flow.ParticipantView, form: dict[str, str]) -> Response:
        step = view.step
        if step is None or step.kind != kind or form.get("step") != step.key:
            return _redirect(token)  # a stale or repeated form: show the current step
        return act(db, view, step, form, token)

    return await _handle_post(token, request, handle)


def _complete_page_step(db, view, step, form: dict[str, str], token: str) -> Response:
    if step.kind == "consent" and form.get("agree") != "yes":
        return _render_step(view, token, error="Please tick the box to confirm that you agree.")
    key = form.get("idempotency_key") or flow.new_idempotency_key()
    try:
        runs.complete_step(db, view.participant, step.key, idempotency_key=key)
    except (ConflictError, NotFoundError):
        pass  # already done by a double submit, or not next: the redirect shows the truth
    return _redirect(token)


@router.post("/p/{token}/survey")
async def post_survey(token: str, request: Request) -> Response:
    return await _post_step(token, request, "survey", _submit_survey)


def _submit_survey(db, view, step, form: dict[str, str], token: str) -> Response:
    instrument = get_instrument(step.instrument)
    values: dict[str, float] = {}
    errors: list[str] = []
    missing: list[str] = []
    for name in instrument.item_names:
        raw = form.get(name, "").strip()
        if raw == "":
            missing.append(name)
            continue
        try:
            value = float(raw)
        except ValueError:
            missing.append(name)
            continue
        values[name] = int(value) if value.is_integer() else value
    if missing:
        errors.append(f"{len(missing)} question(s) are not answered yet (highlighted below).")
        return _render_survey(view, token, values=values, errors=errors, missing=missing, status_code=422)
    try:
        runs.submit_survey(db, view.participant, step.key, values,
                           idempotency_key=form.get("idempotency_key") or flow.new_idempotency_key())
    except SurveyAnswerError as exc:
        return _render_survey(view, token, values=values, errors=[str(exc)], status_code=422)
    except (ConflictError, NotFoundError):
        pass
    return _redirect(token)


# ---- the scene viewer ----------------------------------------------------------------------------


@router.get("/p/{token}/viewer")
def viewer_redirect(token: str) -> Response:
    return RedirectResponse(f"{_base(token)}/viewer/", status_code=307)


@router.get("/p/{token}/viewer/")
def viewer_page(token: str, request: Request) -> Response:
    runtime = _runtime(request)
    loaded = _load(runtime, token)
    if loaded is None:
        return _not_found()
    loaded[0].close()
    return viewer_response(request, viewer_framers(runtime.settings, page_origin(request)))


async def _participant_for_socket(websocket: WebSocket, token: str) -> Participant | None:
    runtime = _runtime(websocket)
    if not origin_allowed(websocket, runtime.settings.public_base_url):
        await websocket.close(code=1008, reason="origin not allowed")
        return None

    def resolve() -> Participant | None:
        with runtime.session_factory() as db:
            try:
                return flow.resolve_participant(db, token)
            except NotFoundError:
                return None

    participant = await run_in_threadpool(resolve)
    if participant is None or participant.status == "withdrawn":
        await websocket.close(code=1008, reason="unknown participant link")
        return None
    return participant


@router.websocket("/p/{token}/viewer")
async def viewer_socket(websocket: WebSocket, token: str) -> None:
    participant = await _participant_for_socket(websocket, token)
    if participant is None:
        return
    runtime = _runtime(websocket)
    try:
        binding = await runtime.ensure_session(participant)
    except (LookupError, SessionLimitError, TeleopStudyError):
        await websocket.close(code=1013, reason="no scene to show")
        return
    await binding.session.serve_viewer(websocket)


# ---- the input channel ---------------------------------------------------------------------------


@router.websocket("/p/{token}/input")
async def input_socket(websocket: WebSocket, token: str) -> None:
    participant = await _participant_for_socket(websocket, token)
    if participant is None:
        return
    runtime = _runtime(websocket)
    try:
        binding = await runtime.ensure_session(participant)
    except LookupError:
        await websocket.accept()
        await websocket.close(code=4004, reason="the next step is not a trial")
        return
    except SessionLimitError as exc:
        await websocket.accept()
        await websocket.send_text(json.dumps({"type": "error", "message": f"The server is busy: {exc}."}))
        await websocket.close(code=1013)
        return
    except TeleopStudyError as exc:  # the trial cannot be set up (a missing checkpoint, ...)
        log.error("cannot prepare the live session of participant %s: %s", participant.code, exc)
        await websocket.accept()
        await websocket.send_text(json.dumps(
            {"type": "error", "message": "This trial cannot start; please tell the experimenter."}))
        await websocket.close(code=1011)
        return
    await websocket.accept()
    session = binding.session

    # One browser window drives a participant's session: a new one takes over, and what was
    # running in the old one is interrupted (it is kept, flagged and repeated).
    previous = binding.socket
    binding.socket = websocket
    session.connect()
    if session.claim_input():
        binding = await runtime.ensure_session(participant)  # a fresh attempt at the same step
    if previous is not None and previous.client_state == WebSocketState.CONNECTED:
        with contextlib.suppress(Exception):
            await previous.close(code=4001, reason="opened in another window")
    # A trial still running here ran under a web server that has gone (a Ray-hosted session): it
    # goes on in this visit.
    carried_on = binding.trial_id if session.snapshot().state == "running" else None
    visit_id = await run_in_threadpool(functools.partial(runtime.open_visit, participant.id, carried_on=carried_on))
    binding.visit_id = visit_id

    # Simulated participants (pilot runs) also receive the observation that replaces the scene.
    sender = asyncio.create_task(_send_status(websocket, runtime, binding, observe=bool(participant.simulated)))
    try:
        # A trial begins only once its attempt is recorded: the start button begins it through the runtime.
        await pump_input(websocket, session, begin=lambda: runtime.begin_trial(binding))
    finally:
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await sender
        if binding.socket is websocket:
            binding.socket = None
        session.disconnect()
        with contextlib.suppress(Exception):
            await run_in_threadpool(runtime.close_visit, visit_id)


def participant_status(snapshot: SessionSnapshot, input_lost: bool, *, observe: bool = False) -> dict[str, Any]:
    """What the HUD may see of a session's snapshot: neutral labels and progress only.

    With ``observe`` (a simulated participant's connection, never a person's) the status also
    carries the session's ``observation``: the arm's joint positions and the episode's seed, which
    stand in for the rendered scene that a person looks at.
    """
    wire = snapshot.to_json()
    status = {key: wire[key] for key in HUD_FIELDS if key in wire}
    last_end = snapshot.last_end
    if last_end is not None and last_end.key == snapshot.key:
        end = last_end.to_json()
        status["last_end"] = {key: end[key] for key in HUD_END_FIELDS}
    status["input_lost"] = input_lost
    if observe and snapshot.observation is not None:
        status["observation"] = snapshot.observation.to_json()
    return status


#: What a participant reads when their live session was lost (its process crashed or its cluster node died).
SESSION_LOST = ("The simulation of this trial stopped unexpectedly. What you did so far is saved. "
                "Press Try again to repeat the trial.")


async def _send_status(websocket: WebSocket, runtime: WebRuntime, binding: ParticipantBinding, *, observe: bool) -> None:
    last = None
    # Snapshots are immutable and replaced when they change, so the same snapshot object with the
    # same input state makes the same status: it is neither rebuilt nor sent again.
    last_source: tuple[SessionSnapshot, bool] | None = None
    key = participant_session_key(binding.participant_id)
    while True:
        if not binding.session.alive and runtime.manager.get(key) is binding.session:
            # Died, not released (a released session has left the manager: the participant is done).
            # The page offers to try again: its reload starts the step again on a session that runs.
            # A session that reports its own loss (a Ray-hosted one, after storing what it had
            # received) has its attempt flagged through that report.
            if getattr(binding.session, "on_lost", None) is None:
                await run_in_threadpool(runtime.session_lost, binding)
            await websocket.send_text(json.dumps({"type": "lost", "message": SESSION_LOST}))
            await websocket.close(code=1012, reason="live session lost")
            return
        if getattr(binding.session, "input_elsewhere", False):
            # The participant opened the study in another window, served by another web server.
            await websocket.close(code=4001, reason="opened in another window")
            return
        snapshot = binding.session.snapshot()
        sample = binding.session.input.sample()
        input_lost = bool(sample.watchdog and sample.age_s is not None)
        if last_source is None or snapshot is not last_source[0] or input_lost != last_source[1]:
            last_source = (snapshot, input_lost)
            status = participant_status(snapshot, input_lost=input_lost, observe=observe)
            text = json.dumps({"type": "status", "status": status})
            if text != last:
                await websocket.send_text(text)
                last = text
        await asyncio.sleep(STATUS_INTERVAL_S)
