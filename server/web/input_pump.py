"""The one input pump: a controller websocket's messages into a live session, and the start button.

The participant's trial page (``/p/<token>/input``) and the experimenter's demonstration page
(``/dashboard/demos/input``) both run :func:`pump_input` on their open socket. Each message is
rate-limited (a connection that keeps sending far above the limit is closed), validated
(:func:`~server.live.input.parse_input`; a rejected one is answered ``{"type": "rejected",
"reason": ...}``) and submitted to the session's input with its arrival time.

The start button is handled here and nowhere else: its rising edge starts the loaded trial when
the session is ``ready`` (through ``begin``, which a caller replaces when it must record the
attempt first) and ends it at the participant's request when it is ``running``. The control loop
ignores the button, so a press reaches the session exactly once.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Awaitable, Callable

from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocket, WebSocketDisconnect

from server.kernel.errors import TeleopStudyError
from server.live.contract import SessionHandle
from server.live.input import InputRejected, RateLimiter, parse_input

log = logging.getLogger(__name__)

#: Sustained input rate allowed per connection, in [1/s], and the burst above it.
RATE_HZ = 120.0
BURST = 40.0
#: Close an input connection that sends this many messages above the rate limit.
MAX_DROPPED = 600


async def pump_input(
    websocket: WebSocket,
    session: SessionHandle,
    *,
    begin: Callable[[], Awaitable[None]] | None = None,
) -> None:
    """Feed ``websocket``'s controller messages to ``session`` until the socket closes.

    Args:
        websocket: An accepted websocket.
        session: The session the input drives (the caller connects and disconnects it).
        begin: Starts the loaded trial on a start press while the session is ready; by default
            :meth:`SessionHandle.start_trial` (in a worker thread).
    """
    limiter = RateLimiter(rate_hz=RATE_HZ, burst=BURST)
    held_start = False
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
            raw = message.get("text")
            if raw is None:
                raw = message.get("bytes") or b""
            received_at = time.monotonic()
            if not limiter.allow():
                if limiter.dropped > MAX_DROPPED:
                    await websocket.close(code=1008, reason="too many messages")
                    break
                continue
            try:
                command = parse_input(raw).command()
            except InputRejected as exc:
                await websocket.send_text(json.dumps({"type": "rejected", "reason": str(exc)}))
                continue
            session.input.submit(command, received_at=received_at)
            if command.start and not held_start:
                await press_start(session, begin)
            held_start = command.start
    except WebSocketDisconnect:
        pass


async def press_start(session: SessionHandle, begin: Callable[[], Awaitable[None]] | None = None) -> None:
    """The start button: start the loaded trial when ready, end the running one; else nothing."""
    state = session.snapshot().state
    try:
        if state == "ready":
            await (begin() if begin is not None else run_in_threadpool(session.start_trial))
        elif state == "running":
            await run_in_threadpool(session.end_trial)
    except TeleopStudyError as exc:
        log.warning("start/finish refused: %s", exc)
