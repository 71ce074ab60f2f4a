"""Relay a browser's viser websocket to a session's loopback-only viser server.

viser's client connects to the URL it was loaded from (``/p/<token>/viewer/`` → websocket
``/p/<token>/viewer``) and offers the subprotocol ``viser-v<version>``; the relay accepts with the
same subprotocol, opens its own connection to ``ws://127.0.0.1:<port>`` and copies binary frames
both ways until either side closes. The web server authenticates the browser before calling
:func:`relay_viewer`, so the viser server itself is never exposed.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gzip
from collections.abc import AsyncIterator, Awaitable, Callable
from importlib import resources

from starlette.websockets import WebSocket, WebSocketDisconnect

#: Largest frame accepted from a browser (camera updates are a few hundred bytes).
MAX_CLIENT_FRAME_BYTES = 256 * 1024


def viser_subprotocol(websocket: WebSocket) -> str | None:
    """The ``viser-v...`` subprotocol the browser offers, if any."""
    for protocol in websocket.scope.get("subprotocols", []):
        if protocol.startswith("viser-v"):
            return protocol
    return None


#: Participants see the scene only: viser's own panel (floating, or the bottom sheet it shows in a
#: narrow window) and notifications are hidden.
VIEWER_STYLE = (
    b"<style>.mantine-Notifications-root,[data-testid=\"floating-panel\"],"
    b".mantine-Paper-root[style*=\"position: fixed\"]{display:none!important}"
    b"body{background:#e9edf2}</style>"
)


@functools.lru_cache(maxsize=1)
def viewer_html() -> tuple[bytes, bytes]:
    """viser's client (one self-contained HTML file shipped in the package) with
    :data:`VIEWER_STYLE` added: (raw, gzipped)."""
    raw = resources.files("viser").joinpath("client/build/index.html").read_bytes()
    head_end = raw.find(b"</head>")
    if head_end >= 0:
        raw = raw[:head_end] + VIEWER_STYLE + raw[head_end:]
    return raw, gzip.compress(raw, compresslevel=6)


#: The browser→viser messages the relay passes on: the camera reports, which viser needs to count a
#: viewer and which orbiting the view sends. The pages use no viser GUI, clicks or uploads, so
#: everything else a browser sends is dropped; among it ``ShareUrlRequest``, which would make the
#: viser server open a public tunnel to the viewer.
ALLOWED_CLIENT_MESSAGES = frozenset({"ViewerCameraMessage"})


@functools.lru_cache(maxsize=1)
def _type_decoder():
    """A msgpack decoder that reads a message's ``type`` and skips the rest (its camera pose
    and such are never built into Python objects: the relay forwards the bytes it got)."""
    import msgspec

    class Typed(msgspec.Struct):
        type: str

    return msgspec.msgpack.Decoder(Typed)


def client_message_type(data: bytes) -> str | None:
    """The ``type`` of a browser→viser message (plain msgpack), or None if it is not one."""
    import msgspec

    try:
        return _type_decoder().decode(data).type
    except msgspec.DecodeError:  # not msgpack, not a map, or no string "type"
        return None


def accepted_client_frame(message: dict) -> bytes | None:
    """The bytes of a browser→viser websocket message that may reach viser (a message type in
    :data:`ALLOWED_CLIENT_MESSAGES`, at most :data:`MAX_CLIENT_FRAME_BYTES`), else None."""
    data = message.get("bytes")
    if data is None or len(data) > MAX_CLIENT_FRAME_BYTES:
        return None
    return data if client_message_type(data) in ALLOWED_CLIENT_MESSAGES else None


async def relay_viewer(websocket: WebSocket, port: int | None) -> None:
    """Accept ``websocket`` and relay it to the viser server on ``127.0.0.1:port`` until closed.

    Everything viser sends reaches the browser; of what the browser sends, only the message types
    in :data:`ALLOWED_CLIENT_MESSAGES` reach viser (for participants and observers alike).

    Args:
        websocket: The browser's connection, already authorised, not yet accepted.
        port: The session's viser port; None (nothing loaded yet) closes the websocket.
    """
    import websockets.asyncio.client
    import websockets.exceptions
    from websockets.typing import Subprotocol

    protocol = viser_subprotocol(websocket)
    if port is None:
        await websocket.close(code=1013, reason="no scene to show")
        return
    try:
        upstream = await websockets.asyncio.client.connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=[Subprotocol(protocol)] if protocol else None,
            max_size=64 * 1024 * 1024,
            compression=None,
            open_timeout=5,
            ping_interval=None,
        )
    except (OSError, asyncio.TimeoutError, websockets.exceptions.WebSocketException):
        await websocket.close(code=1011, reason="viewer unavailable")
        return
    await websocket.accept(subprotocol=protocol)

    async def frames() -> AsyncIterator[bytes]:
        async for frame in upstream:
            if isinstance(frame, bytes):
                yield frame

    try:
        await pump_viewer(websocket, upstream.send, frames(), errors=(websockets.exceptions.ConnectionClosed,))
    finally:
        await upstream.close()


async def pump_viewer(
    websocket: WebSocket,
    send: Callable[[bytes], Awaitable[None]],
    frames: AsyncIterator[bytes],
    *,
    errors: tuple[type[BaseException], ...] = (),
) -> None:
    """Copy ``frames`` (viser's messages) to the accepted browser ``websocket``, and the browser's
    messages that may reach viser (:func:`accepted_client_frame`) to ``send``, until either side
    ends; then close the browser's websocket. ``errors`` are the upstream's own ways of ending."""

    async def browser_to_viser() -> None:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = accepted_client_frame(message)
            if data is not None:
                await send(data)

    async def viser_to_browser() -> None:
        async for frame in frames:
            await websocket.send_bytes(frame)

    tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError, *errors):
                await task
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await websocket.close()
