"""The experimenter dashboard under ``/dashboard``: studies, participants' progress, live sessions,
and demonstration recording.

Login uses the same accounts, tokens and cookie as the REST API (:func:`server.api.deps.cookie_user`);
the browser keeps the token in an ``HttpOnly``, ``SameSite=Strict`` cookie, and every
state-changing request must also carry this server's ``Origin``. Users see only the studies they
are members of (admins: all); in a study any member may look, owners and experimenters enrol,
abort, reset or record (:mod:`server.services.membership`). One module per concern:

* :mod:`.access`: who is logged in and who may change things (shared by the others);
* :mod:`.login`: ``/dashboard/login`` and ``/dashboard/logout``;
* :mod:`.studies`: ``/dashboard`` lists the studies and the live sessions, ``/dashboard/studies/<id>``
  a study's participants with their progress;
* :mod:`.members`: the study page's members section: owners add, change and remove members;
* :mod:`.participants`: enrolment, the new links (shown once, with a copy button), reissuing and
  withdrawing, and the data download;
* :mod:`.live`: ``/dashboard/live/<participant id>`` watches a running session: the same scene
  (its own viewer connection, which sends nothing back), the HUD state with the real
  condition, the participant's latest input, and buttons to abort the trial or reset the scene;
* :mod:`.builder`: ``/dashboard/builder`` writes, checks and previews a protocol, creates the study,
  and publishes new protocol versions (admins and experimenters);
* :mod:`.demos`: ``/dashboard/demos`` drives a task with ``cartesian_ms`` in the browser (through the
  same input pump as a participant, :mod:`server.web.input_pump`) and saves the episodes with
  :class:`~server.live.recording.DemoRecorder` for ``teleop-study train``.
"""

from __future__ import annotations

from fastapi import APIRouter

from server.web.dashboard import builder, demos, live, login, members, participants, studies

router = APIRouter(include_in_schema=False)
for _module in (login, studies, participants, members, live, demos, builder):
    router.include_router(_module.router)

__all__ = ["router"]
