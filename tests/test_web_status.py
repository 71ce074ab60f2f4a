"""The HUD status loop of a participant's input websocket: what it sends, and what it rebuilds."""

from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass

import pytest

from server.live.input import InputSample
from server.live.snapshot import SessionSnapshot
from server.web import participant_pages

READY = SessionSnapshot(state="ready", key="t1", label="Interface A", connected=True, time_left_s=30.0,
                        time_limit_s=30.0, mode=0, n_modes=1, allow_reset=True)


class Input:
    def __init__(self) -> None:
        self.age_s: float | None = 0.01

    def sample(self) -> InputSample:
        age = self.age_s
        return InputSample(axes=(0.0, 0.0), trigger=0.0, mode=False, reset=False, start=False, age_s=age,
                           watchdog=age is None or age > 0.1)


class Session:
    """Serves ``snapshots[i]`` at the i-th look, then stops being alive (which ends the loop)."""

    def __init__(self, snapshots: list[SessionSnapshot], on_look=None) -> None:
        self.snapshots = snapshots
        self.looks = 0
        self.input = Input()
        self.on_look = on_look

    @property
    def alive(self) -> bool:
        return self.looks < len(self.snapshots)

    def snapshot(self) -> SessionSnapshot:
        snapshot = self.snapshots[self.looks]
        if self.on_look is not None:
            self.on_look(self, self.looks)
        self.looks += 1
        return snapshot


@dataclass
class Binding:
    session: Session
    participant_id: int = 1


class Socket:
    def __init__(self) -> None:
        self.texts: list[dict] = []

    async def send_text(self, text: str) -> None:
        self.texts.append(json.loads(text))

    async def close(self, code: int = 1000, reason: str = "") -> None:
        pass


@pytest.fixture
def built(monkeypatch) -> list[SessionSnapshot]:
    """The snapshots the loop built a status from."""
    built: list[SessionSnapshot] = []
    real = participant_pages.participant_status

    def counting(snapshot, input_lost, *, observe=False):
        built.append(snapshot)
        return real(snapshot, input_lost, observe=observe)

    monkeypatch.setattr(participant_pages, "participant_status", counting)
    monkeypatch.setattr(participant_pages, "STATUS_INTERVAL_S", 0.0)
    return built


class Manager:
    """Still holds the session when it stops being alive: it died (not released), so the loop ends
    with the "lost" message."""

    def __init__(self, session: Session) -> None:
        self.session = session

    def get(self, key: str) -> Session:
        return self.session


class Runtime:
    def __init__(self, session: Session) -> None:
        self.manager = Manager(session)

    def session_lost(self, binding: Binding) -> None:
        pass


def run(session: Session) -> list[dict]:
    socket = Socket()
    asyncio.run(participant_pages._send_status(socket, Runtime(session), Binding(session), observe=False))
    return socket.texts


def test_the_same_snapshot_is_neither_rebuilt_nor_resent(built):
    texts = run(Session([READY] * 5))
    assert built == [READY]
    assert [t["type"] for t in texts] == ["status", "lost"]


def test_a_new_snapshot_or_a_lost_input_makes_a_new_status(built):
    later = SessionSnapshot(**(vars(READY) | {"time_left_s": 29.5}))

    def lose_input(session: Session, look: int) -> None:
        if look == 3:
            session.input.age_s = 0.5  # the watchdog fired: the HUD says the input is lost

    texts = run(Session([READY, READY, later, later, later], on_look=lose_input))
    assert built == [READY, later, later]
    statuses = [t["status"] for t in texts if t["type"] == "status"]
    assert [(s["time_left_s"], s["input_lost"]) for s in statuses] == [(30.0, False), (29.5, False), (29.5, True)]


def test_an_equal_snapshot_that_was_rebuilt_is_not_resent(built):
    texts = run(Session([READY, SessionSnapshot(**vars(READY))]))
    assert len(built) == 2
    assert [t["type"] for t in texts] == ["status", "lost"]
