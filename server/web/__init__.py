"""The participant web experience and the experimenter dashboard.

The pages (:mod:`.participant`, :mod:`.dashboard`) sit on :mod:`.runtime` (each participant's live
session and storage glue) and :mod:`.input_pump` (the one controller-socket loop, owner of the
start button); the use cases they share with the pilots are :mod:`server.services.participation`.

Two calls plug it into the application factory:

* :func:`include_web` adds the routers (participant pages under ``/p/<token>``, the dashboard under
  ``/dashboard``, static files under ``/static/web``);
* :func:`web_lifespan`, entered inside the app's lifespan, starts the live-session manager and
  stops it (interrupting and saving any running trial) when the app shuts down.

Both read ``app.state.settings`` and ``app.state.session_factory``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator

from fastapi import FastAPI
from starlette.concurrency import run_in_threadpool


def include_web(app: FastAPI) -> None:
    """Add the participant and dashboard routers to ``app``."""
    from server.web import dashboard, participant_pages

    app.include_router(participant_pages.router)
    app.include_router(dashboard.router)


@contextlib.asynccontextmanager
async def web_lifespan(app: FastAPI, *, max_sessions: int | None = None) -> AsyncIterator[None]:
    """Run the live-session manager for the app's lifetime (``app.state.live``, ``app.state.web``).

    Args:
        max_sessions: Session slots; defaults to ``app.state.max_live_sessions`` when set, else
            the settings' ``max_live_sessions``.

    Each session runs in a process of its own (``app.state.live_isolation = "thread"`` keeps them
    in the server's process, which holds fewer sessions at 100 Hz). With the settings'
    ``ray_address`` (``serve --ray``), each runs in a Ray actor on the cluster instead, and the
    cluster's room bounds them.
    """
    from server.live.manager import SessionManager
    from server.web.runtime import WebRuntime

    settings = app.state.settings
    if max_sessions is None:
        max_sessions = int(getattr(app.state, "max_live_sessions", settings.max_live_sessions))
    isolation = getattr(app.state, "live_isolation", "process")
    leave_cluster, ray_session = None, None
    if settings.ray_address or isolation == "ray":
        import functools

        from server.cluster.sessions import RaySession, join_cluster

        if settings.ray_address:
            leave_cluster = await run_in_threadpool(join_cluster, settings.ray_address)
        isolation = "ray"
        ray_session = functools.partial(
            RaySession, namespace=settings.ray_namespace, resources=settings.ray_session_resources,
        )
    per_process = int(getattr(app.state, "live_sessions_per_process", settings.live_sessions_per_process))
    manager = SessionManager(max_sessions=max_sessions, isolation=isolation, ray_session=ray_session,
                             sessions_per_process=per_process, realtime_priority=settings.live_realtime_priority)
    manager.start()
    app.state.live = manager
    app.state.web = runtime = WebRuntime(settings, app.state.session_factory, manager)
    sweeper = None
    if isolation == "ray":
        from server.cluster.sessions import session_exists
        from server.web.runtime import participant_session_key

        runtime.session_runs_anywhere = lambda participant_id: session_exists(
            participant_session_key(participant_id), settings.ray_namespace)
        sweeper = asyncio.create_task(_sweep_orphaned(runtime))
    try:
        yield
    finally:
        if sweeper is not None:
            sweeper.cancel()
        await run_in_threadpool(manager.stop)
        if leave_cluster is not None:
            leave_cluster()


#: How often a web server with Ray-hosted sessions looks for attempts whose session runs nowhere, in [s].
SWEEP_INTERVAL_S = 60.0


async def _sweep_orphaned(runtime) -> None:  # noqa: ANN001 (a WebRuntime)
    log = logging.getLogger(__name__)
    while True:
        await asyncio.sleep(SWEEP_INTERVAL_S)
        try:
            await run_in_threadpool(runtime.sweep_orphaned)
        except Exception:  # noqa: BLE001 - the next sweep tries again
            log.exception("the sweep of orphaned attempts failed")


__all__ = ["include_web", "web_lifespan"]
