"""The study builder: write or load a protocol, see its problems at their lines, preview the plan,
create the study, and later publish a new protocol version.

Admins and experimenters only (analysts get 403). Validation is the command line's
(:func:`server.protocols.diagnostics.diagnose`, the messages of ``protocol validate``), with the
checkpoint files checked as ``study create`` does; creating and publishing go through the same
services as ``POST /api/studies`` and ``PUT /api/studies/<id>/protocol``, so the refusals
(a name taken, a closed study, a version that would break enrolled participants) and the audit log
are theirs.

* ``GET /dashboard/builder`` (``?start=<shipped file>``) and ``POST /dashboard/builder`` with
  ``action`` = ``check`` | ``preview`` | ``create``;
* ``GET /dashboard/builder/studies/<id>`` and ``POST`` with ``action`` = ``compare`` | ``publish``.
"""

from __future__ import annotations

import difflib
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import RedirectResponse, Response
from starlette.concurrency import run_in_threadpool

from server.core.config import PROJECT_ROOT
from server.protocols import registered_names
from server.protocols.diagnostics import Diagnosis, Problem, checkpoint_slots, diagnose
from server.protocols.preview import preview
from server.services import studies
from server.services.checkpoints import CheckpointInfo, catalog, fitting
from server.services.errors import ConflictError
from server.api.deps import actor_of
from server.web.dashboard.access import TITLE, control_page_user, control_user, page, runtime_of, study_access
from server.web.rendering import RowId, read_form, render

router = APIRouter(prefix="/dashboard/builder", include_in_schema=False)

SHIPPED_PROTOCOLS = PROJECT_ROOT / "study_protocols"
#: A protocol text posted from the builder (the shipped ones are under 10 KiB).
MAX_PROTOCOL_BYTES = 512 * 1024
MAX_SEED = 2**63


@dataclass(frozen=True)
class Edited:
    """What the builder was sent: the text (newlines normalised) and the seed field."""

    text: str
    seed: int | None
    seed_problem: str | None
    action: str


def shipped_protocols() -> list[str]:
    return sorted(path.name for path in SHIPPED_PROTOCOLS.glob("*.yaml"))


@router.get("")
def builder_page(request: Request, start: str | None = None) -> Response:
    user, refused = control_page_user(request)
    if refused is not None:
        return refused
    text, message = "", None
    if start is not None:
        if start in shipped_protocols():
            text = (SHIPPED_PROTOCOLS / start).read_text(encoding="utf-8")
        else:
            message = f"no shipped protocol {start!r}; shipped: {', '.join(shipped_protocols())}"
    return page("dash_builder.html", user, **_editor(request, text, None, None, message=message))


@router.post("")
async def builder_post(request: Request) -> Response:
    return await _posted(request, _builder_action)


def _builder_action(request: Request, user, edited: Edited) -> Response:
    runtime = runtime_of(request)
    diagnosis = _diagnose(request, edited.text)
    seed = _preview_seed(edited, diagnosis)
    if edited.action == "create" and diagnosis.valid and edited.seed_problem is None:
        with runtime.session_factory() as db:
            try:
                study = studies.create_study(db, diagnosis.protocol, edited.text, actor=actor_of(user), seed=seed,
                                             owner=user)
            except ConflictError as exc:
                context = _editor(request, edited.text, diagnosis, seed, message=f"Not created: {exc}", with_preview=True)
                return page("dash_builder.html", user, status_code=409, **context)
            return RedirectResponse(f"/dashboard/studies/{study.id}", status_code=303)
    context = _editor(request, edited.text, diagnosis, seed, message=edited.seed_problem,
                      with_preview=edited.action in ("preview", "create"))
    return page("dash_builder.html", user, status_code=200 if diagnosis.valid else 422, **context)


@router.get("/studies/{study_id}")
def version_page(study_id: RowId, request: Request) -> Response:
    user, refused = control_page_user(request)
    if refused is not None:
        return refused
    with runtime_of(request).session_factory() as db:
        _user, study, refused = study_access(request, db, study_id, need="run")
        if refused is not None:
            return refused
        current = studies.latest_version(db, study)
        context = _editor(request, current.source, None, study.seed, seed_editable=False)
        return page("dash_builder_version.html", user, study=study, current=current, diff=None,
                    conflicts=[], published=None, **context)


@router.post("/studies/{study_id}")
async def version_post(study_id: RowId, request: Request) -> Response:
    return await _posted(request, _version_action, study_id)


async def _posted(request: Request, action, *args) -> Response:
    """A builder form post: an admin or experimenter from this origin, a protocol within the limit,
    then ``action(request, user, edited, *args)`` off the event loop."""
    user, refused = control_user(request)
    if refused is not None:
        return refused
    edited = await _read_edited(request)
    if isinstance(edited, Response):
        return edited
    return await run_in_threadpool(action, request, user, edited, *args)


def _version_action(request: Request, user, edited: Edited, study_id: int) -> Response:
    with runtime_of(request).session_factory() as db:
        _user, study, refused = study_access(request, db, study_id, control=True)
        if refused is not None:
            return refused
        current = studies.latest_version(db, study)
        diff = unified_diff(current.source, edited.text, current.version)
        diagnosis = _diagnose(request, edited.text)
        conflicts = studies.enrolled_conflicts(db, study, diagnosis.protocol) if diagnosis.valid else []
        message, published, status = None, None, 200 if diagnosis.valid else 422
        if edited.action == "publish" and diagnosis.valid:
            try:
                published = studies.update_protocol(db, study, diagnosis.protocol, edited.text, actor=f"user:{user.username}")
            except ConflictError as exc:
                # The conflicts are listed one by one on the page; other refusals say themselves.
                message = "Not published." if conflicts else f"Not published: {exc}"
                status = 409
        context = _editor(request, edited.text, diagnosis, study.seed, message=message, with_preview=True,
                          seed_editable=False)
        return page("dash_builder_version.html", user, status_code=status, study=study, current=current, diff=diff,
                    conflicts=conflicts, published=published, **context)


def unified_diff(before: str, after: str, version: int) -> list[str]:
    """The change from version ``version`` to the edited text, as unified-diff lines."""
    return list(difflib.unified_diff(before.splitlines(), after.splitlines(), fromfile=f"version {version}",
                                     tofile="edited", lineterm=""))


async def _read_edited(request: Request) -> Edited | Response:
    body = await request.body()
    if len(body) > MAX_PROTOCOL_BYTES:
        return render("message.html", status_code=413, title=TITLE, heading="Protocol too large",
                      message=f"The protocol is {len(body)} bytes; the builder takes at most {MAX_PROTOCOL_BYTES}.")
    form = await read_form(request, max_bytes=MAX_PROTOCOL_BYTES, max_fields=10)
    seed, problem = _parse_seed(form.get("seed", ""))
    text = form.get("protocol_yaml", "").replace("\r\n", "\n")
    return Edited(text=text, seed=seed, seed_problem=problem, action=form.get("action", "check"))


def _parse_seed(raw: str) -> tuple[int | None, str | None]:
    raw = raw.strip()
    if not raw:
        return None, None
    if raw.isdigit() and int(raw) < MAX_SEED:
        return int(raw), None
    return None, f"seed must be an integer in [0, 2**63), got {raw!r}"


def _preview_seed(edited: Edited, diagnosis: Diagnosis) -> int | None:
    """The form's seed, else the protocol's, else one drawn now (kept in the form for create)."""
    if edited.seed is not None:
        return edited.seed
    if diagnosis.valid and diagnosis.protocol.seed is not None:
        return diagnosis.protocol.seed
    return secrets.randbelow(MAX_SEED) if diagnosis.valid else None


def _diagnose(request: Request, text: str) -> Diagnosis:
    if not text.strip():
        return Diagnosis(None, [Problem(None, "(top level)", "the protocol is empty: paste one, upload a file or start from a shipped one")])
    return diagnose(text, checkpoint_dir=runtime_of(request).settings.checkpoint_dir)


def _editor(request: Request, text: str, diagnosis: Diagnosis | None, seed: int | None, *,
            message: str | None = None, with_preview: bool = False, seed_editable: bool = True) -> dict[str, Any]:
    """The context the editor, its problems, the plan preview and the checkpoint lists render from."""
    problems = diagnosis.problems if diagnosis is not None else []
    plan = preview(diagnosis.protocol, seed) if with_preview and diagnosis is not None and diagnosis.valid else None
    return {
        "text": text, "problems": problems, "excerpt": problem_excerpt(text, problems),
        "checked": diagnosis is not None, "valid": bool(diagnosis and diagnosis.valid),
        "seed": "" if seed is None else seed, "seed_editable": seed_editable, "message": message, "plan": plan,
        "picks": _checkpoint_picks(request, text), "shipped": shipped_protocols(),
    }


def problem_excerpt(text: str, problems: list[Problem], *, context: int = 2) -> list[tuple[int, str, bool] | None]:
    """The lines around each problem's line as (number, text, has a problem); None marks a gap."""
    bad = {p.line for p in problems if p.line is not None}
    lines = text.split("\n")
    shown = sorted({n for line in bad for n in range(line - context, line + context + 1) if 1 <= n <= len(lines)})
    excerpt: list[tuple[int, str, bool] | None] = []
    for number in shown:
        if excerpt and excerpt[-1] is not None and excerpt[-1][0] != number - 1:
            excerpt.append(None)
        excerpt.append((number, lines[number - 1], number in bad))
    return excerpt


def _checkpoint_picks(request: Request, text: str) -> list[tuple[Any, list[CheckpointInfo]]]:
    """Each condition on a learned map with the checkpoints on this server that fit its map and robot."""
    learned = {name for name, info in registered_names().maps.items() if info.needs_checkpoint}
    slots = checkpoint_slots(text, learned)
    if not slots:
        return []
    available = catalog(Path(runtime_of(request).settings.checkpoint_dir))
    return [(slot, fitting(available, slot.map, slot.robot or "")) for slot in slots]

