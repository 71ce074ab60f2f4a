"""Shared helpers of the web and browser tests: an app on its own database, served by uvicorn on a
free port in a thread, a study with enrolled participants, and headless Chromium with a simulated
gamepad."""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from fastapi import FastAPI

# The browser, its flags and the simulated gamepad are the browser benchmark's (one definition).
from server.bench.browser import CHROMIUM, CHROMIUM_ARGS, FAKE_GAMEPAD, chromium, wait_until  # noqa: F401
from server.core.config import Settings
from server.storage import upgrade


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_settings(tmp: Path, **overrides) -> Settings:
    url = f"sqlite:///{tmp / 'study.db'}"
    upgrade(url)
    return Settings(database_url=url, data_dir=tmp, **overrides)


def build_app(settings: Settings) -> FastAPI:
    """The application under test, from the project's app factory, on its own database."""
    from server.api.app import create_app

    return create_app(settings)


@dataclass
class Enrolled:
    code: str
    token: str
    link: str


def create_study(app: FastAPI, protocol_path: Path, n: int, base_url: str) -> list[Enrolled]:
    """Create a study from ``protocol_path`` and enrol ``n`` participants; returns their links."""
    from server.protocols import load_protocol
    from server.services import enrolment, studies

    protocol, source = load_protocol(protocol_path)
    with app.state.session_factory() as db:
        study = studies.create_study(db, protocol, source, actor="test")
        rows = enrolment.enroll(db, study, n, actor="test", base_url=base_url)
    return [Enrolled(r.participant, r.token, r.link) for r in rows]


class ServerThread:
    """uvicorn serving ``app`` on 127.0.0.1:``port`` in a daemon thread."""

    def __init__(self, app: FastAPI, port: int, config=None) -> None:
        import uvicorn

        self.app = app
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        from server.api.app import WS_PER_MESSAGE_DEFLATE

        config = config or uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on",
                                          ws_per_message_deflate=WS_PER_MESSAGE_DEFLATE)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, name="uvicorn-test", daemon=True)

    def __enter__(self) -> ServerThread:
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the test server did not start")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(20)


def complete_page_steps(base_url: str, token: str) -> None:
    """Accept the consent and the instructions over plain HTTP (as the forms would)."""
    import re

    import httpx

    headers = {"origin": base_url}
    with httpx.Client(base_url=base_url, headers=headers, follow_redirects=True, timeout=30) as client:
        for step, extra in (("consent", {"agree": "yes"}), ("instructions", {})):
            page = client.get(f"/p/{token}").text
            key = re.search(r'name="idempotency_key" value="([^"]+)"', page).group(1)
            client.post(f"/p/{token}/{step}", data={"step": step, "idempotency_key": key, **extra})


def drive_trial(base_url: str, token: str, *, seconds: float = 0.3, finish: bool = True):
    """Run the participant's next trial over the input websocket, as a browser would.

    With ``finish`` False the trial keeps running: a thread keeps sending the same input (the server
    interrupts a trial after a few seconds of silence) until the returned handle's ``close()``.
    Otherwise returns None once the finished trial is saved.
    """
    import json

    from websockets.sync.client import connect

    from server.live.input import encode_input

    ws = connect(base_url.replace("http", "ws", 1) + f"/p/{token}/input", additional_headers={"Origin": base_url})

    def until(predicate, timeout_s: float = 20.0) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            message = json.loads(ws.recv(timeout=timeout_s))
            if message["type"] == "status" and predicate(message["status"]):
                return message["status"]
        raise AssertionError("the trial never reached the expected state")

    until(lambda s: s["state"] == "ready")
    ws.send(encode_input(1, (0, 0), start=True))
    ws.send(encode_input(2, (0, 0)))
    until(lambda s: s["state"] == "running")
    seq, end = 3, time.monotonic() + seconds
    while time.monotonic() < end:
        ws.send(encode_input(seq, (0.3, 0.6)))
        seq += 1
        time.sleep(0.02)
    if not finish:
        return _KeepSending(ws, seq)
    ws.send(encode_input(seq, (0, 0), start=True))
    until(lambda s: (s.get("last_end") or {}).get("saved"))
    ws.close()
    return None


def answer_survey(base_url: str, token: str) -> str:
    """Answer the participant's next survey step with valid scores; returns its instrument name."""
    import re

    import httpx

    from server.protocols import get_instrument

    with httpx.Client(base_url=base_url, headers={"origin": base_url}, follow_redirects=True, timeout=30) as client:
        page = client.get(f"/p/{token}").text
        step = re.search(r'name="step" value="([^"]+)"', page).group(1)
        key = re.search(r'name="idempotency_key" value="([^"]+)"', page).group(1)
        instrument = get_instrument(step.rsplit(".", 1)[1])
        answers = {name: ("1" if name.startswith("pair:") else str(instrument.minimum)) for name in instrument.item_names}
        client.post(f"/p/{token}/survey", data={"step": step, "idempotency_key": key, **answers})
    return instrument.name


class _KeepSending:
    """Keeps a participant's input flowing in a thread, like an idle browser tab in front."""

    def __init__(self, ws, seq: int) -> None:
        from server.live.input import encode_input

        self.ws = ws
        self.stop = threading.Event()

        def run() -> None:
            n = seq
            while not self.stop.wait(0.03):
                n += 1
                try:
                    ws.send(encode_input(n, (0.3, 0.6)))
                    while True:  # drain the status messages
                        ws.recv(timeout=0)
                except TimeoutError:
                    continue
                except Exception:
                    return

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.ws.close()
