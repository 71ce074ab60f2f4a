"""Contention for SQLite's write lock: a flood of failed logins leaves the participant pages
answering and gives no 500 (the password check runs outside any transaction, so no write lock is
held during scrypt, and at most two checks run at once, waiting on the event loop rather than on
worker threads); a trial result that meets a locked database is stored once the lock is free."""

from __future__ import annotations

import asyncio
import contextlib
import sqlite3
import threading
import time
from pathlib import Path

import anyio
import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.exc import OperationalError

from server.live.input import encode_input
from server.live.trial import TrialResult
from server.services import accounts, participation
from server.storage.tables import Participant, Trial
from tests.e2e.support import ServerThread, build_app, create_study, free_port, make_settings
from tests.test_web_participant import pass_intro, status_until

PROTOCOL = Path(__file__).parent / "e2e" / "protocol_e2e.yaml"
LOGINS = 60


async def _flood(url: str, tokens: list[str]) -> tuple[list[int], list[tuple[int, float]], float]:
    """Fire LOGINS bogus logins at once (API and dashboard, unknown usernames) and, while they run,
    fetch participant pages one after another. Returns the login statuses, each page's (status,
    seconds) and how long the flood took."""
    limits = httpx.Limits(max_connections=None, max_keepalive_connections=None)
    async with httpx.AsyncClient(base_url=url, timeout=120, limits=limits) as client:

        async def bogus(i: int) -> int:
            if i % 2:
                form = {"username": f"guess{i}", "password": "not the password"}
                response = await client.post("/dashboard/login", data=form, headers={"Origin": url})
            else:
                response = await client.post(
                    "/api/auth/login", json={"username": f"guess{i}", "password": "not the password"}
                )
            return response.status_code

        started = time.perf_counter()
        logins = [asyncio.create_task(bogus(i)) for i in range(LOGINS)]
        pages: list[tuple[int, float]] = []
        await asyncio.sleep(0.3)  # the logins are in
        while not all(task.done() for task in logins) and len(pages) < 40:
            token = tokens[len(pages) % len(tokens)]
            before = time.perf_counter()
            response = await client.get(f"/p/{token}")
            pages.append((response.status_code, time.perf_counter() - before))
        codes = await asyncio.gather(*logins)
        return codes, pages, time.perf_counter() - started


def test_a_login_flood_leaves_participant_pages_answering_and_gives_no_500(tmp_path):
    # A short lock wait: a login that held the write lock through scrypt made waiting pages fail.
    settings = make_settings(tmp_path, port=free_port(), sqlite_busy_timeout_ms=3000)
    app = build_app(settings)
    with ServerThread(app, settings.port) as server:
        enrolled = create_study(app, PROTOCOL, 3, server.url)
        codes, pages, flood_s = asyncio.run(_flood(server.url, [e.token for e in enrolled]))
    assert sorted(set(codes)) == [401], codes
    assert pages, "the flood ended before any participant page was asked for"
    assert {status for status, _ in pages} == {200}, pages
    slowest = max(seconds for _, seconds in pages)
    # Each page answers in a fraction of the flood, not after it: nothing queues behind scrypt.
    assert slowest < max(1.0, flood_s / 4), (slowest, flood_s, pages)


def test_at_most_two_password_checks_run_at_once_and_none_inside_a_transaction(tmp_path, monkeypatch):
    settings = make_settings(tmp_path)
    app = build_app(settings)
    running, most, in_transaction = [0], [0], []
    lock = threading.Lock()
    real_check = accounts.password_matches

    def counted(user, password):
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        try:
            return real_check(user, password)
        finally:
            with lock:
                running[0] -= 1

    monkeypatch.setattr(accounts, "password_matches", counted)
    throttle = accounts.LoginThrottle()

    async def attempt(i: int) -> None:
        with app.state.session_factory() as db:
            with pytest.raises(accounts.AuthenticationError):
                await throttle.authenticate(db, username=f"guess{i}", password="not the password", client="x")
            in_transaction.append(db.in_transaction())

    async def flood() -> None:
        async with anyio.create_task_group() as group:
            for i in range(8):
                group.start_soon(attempt, i)

    anyio.run(flood)
    assert most[0] == accounts.CONCURRENT_PASSWORD_CHECKS == 2
    assert in_transaction == [False] * 8


def _hold_write_lock(path: Path, seconds: float) -> threading.Event:
    """Take SQLite's write lock on ``path`` from another connection; release it after ``seconds``.
    Returns an event set once the lock is held."""
    held = threading.Event()

    def hold() -> None:
        connection = sqlite3.connect(path, isolation_level=None)
        connection.execute("BEGIN IMMEDIATE")
        held.set()
        time.sleep(seconds)
        connection.execute("ROLLBACK")
        connection.close()

    threading.Thread(target=hold, daemon=True).start()
    held.wait(5)
    return held


@contextlib.contextmanager
def _trial_ready(tmp_path: Path):
    """A one-participant study on SQLite whose writers give up on the lock after 0.2 s, and that
    participant's input socket once the trial page is ready: yields ``(app, websocket)``."""
    app = build_app(make_settings(tmp_path, sqlite_busy_timeout_ms=200))
    with TestClient(app) as client:
        (person,) = create_study(app, PROTOCOL, 1, "http://testserver")
        pass_intro(client, person.token)
        with client.websocket_connect(f"/p/{person.token}/input", headers={"origin": "http://testserver"}) as ws:
            status_until(ws, lambda s: s["state"] == "ready")
            yield app, ws


def _attempts(app) -> list[tuple[int, str]]:
    with app.state.session_factory() as db:
        participant = db.scalars(select(Participant)).one()
        return db.execute(select(Trial.attempt, Trial.status).where(Trial.participant_id == participant.id)).all()


def test_a_trial_result_that_meets_a_locked_database_is_stored_when_the_lock_frees(tmp_path):
    # One try at storing the result fails while the lock is held.
    with _trial_ready(tmp_path) as (app, ws):
        ws.send_text(encode_input(1, (0, 0), start=True))
        ws.send_text(encode_input(2, (0, 0)))
        status_until(ws, lambda s: s["state"] == "running")
        for seq in range(3, 20):
            ws.send_text(encode_input(seq, (0.0, 1.0)))
            time.sleep(0.02)
        _hold_write_lock(tmp_path / "study.db", seconds=1.5)
        ws.send_text(encode_input(20, (0, 0), start=True))
        end = status_until(ws, lambda s: (s.get("last_end") or {}).get("saved") or (s.get("last_end") or {}).get("error"))
        assert end["last_end"]["saved"] and not end["last_end"]["error"], end
        assert _attempts(app) == [(1, "completed")]


def test_a_start_press_that_meets_a_locked_database_begins_the_trial_when_the_lock_frees(tmp_path):
    """With many sessions storing ticks on SQLite, recording a new attempt can wait past the lock
    timeout: the start is tried again, under the same idempotency key (one attempt, not two)."""
    with _trial_ready(tmp_path) as (app, ws):
        _hold_write_lock(tmp_path / "study.db", seconds=1.2)
        ws.send_text(encode_input(1, (0, 0), start=True))
        ws.send_text(encode_input(2, (0, 0)))
        status_until(ws, lambda s: s["state"] == "running", timeout_s=30)
        assert _attempts(app) == [(1, "running")]


def test_storing_gives_up_after_its_tries_and_says_so(tmp_path):
    """The last failure is raised, so the session's HUD says that saving failed."""
    settings = make_settings(tmp_path, sqlite_busy_timeout_ms=50)
    app = build_app(settings)
    result = TrialResult(
        key="practice.1", spec=None, end_reason="participant", interruption=None, success=False, outcome="failed",
        duration_s=1.0, subtasks={}, metrics={}, events=[], ticks={}, mode_labels=[], started_at=0.0, ended_at=1.0,
    )
    waits: list[float] = []
    _hold_write_lock(tmp_path / "study.db", seconds=5)
    with pytest.raises(OperationalError, match="database is locked"):
        participation.store_result_until_saved(
            app.state.session_factory, 1, result, attempts=4, first_wait_s=0.1, sleep=waits.append
        )
    assert waits == [0.1, 0.2, 0.4]
