"""kill -9 of ``serve`` mid-trial, then a restart: the attempt is interrupted (with its duration), at
most the last second of its ticks is missing, and the export lists it in interrupted_trials.csv."""

from __future__ import annotations

import asyncio
import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
from sqlalchemy import select

from server.cli import main
from server.storage import make_engine, make_session_factory
from server.storage.tables import TickBatch, Trial, Visit
from server.storage.ticks import decode_batch
from tests.e2e.support import free_port

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 100.0


def start_serve(db_url: str, port: int, cwd: Path, *, until: str) -> tuple[subprocess.Popen, list[str]]:
    """``teleop-study serve`` in a child process; returns it once a start-up line contains ``until``."""
    env = {key: value for key, value in os.environ.items() if not key.startswith("TELEOP_")}
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--db", db_url, "--port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd, env=env,
    )
    lines: list[str] = []
    while not any(until in line for line in lines):
        line = proc.stdout.readline()
        assert line, "server exited:\n" + "\n".join(lines)
        lines.append(line.rstrip())
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{base}/api/health", timeout=1).status_code == 200:
                return proc, lines
        except httpx.HTTPError:
            pass
        assert time.monotonic() < deadline, "the server did not answer"
        time.sleep(0.2)


def pass_intro(base: str, token: str) -> None:
    """Consent and instructions, as the browser posts them (with this server's Origin)."""
    with httpx.Client(base_url=base, headers={"Origin": base}, timeout=30) as client:
        for step, extra in (("consent", {"agree": "yes"}), ("instructions", {})):
            page = client.get(f"/p/{token}").text
            key = re.search(r'name="idempotency_key" value="([^"]+)"', page).group(1)
            assert client.post(f"/p/{token}/{step}", data={"step": step, "idempotency_key": key, **extra}).status_code < 400


async def drive_trial(base: str, token: str, *, seconds: float) -> float:
    """Start the practice trial over the input socket and move the stick at 30 Hz for ``seconds``
    of trial time; returns the trial time the last status showed."""
    import websockets.asyncio.client

    url = base.replace("http://", "ws://") + f"/p/{token}/input"
    seq = 0
    shown = {"state": None, "trial_time_s": 0.0}

    async with websockets.asyncio.client.connect(url, additional_headers={"Origin": base}) as ws:

        async def receive() -> None:
            async for text in ws:
                message = json.loads(text)
                if message.get("type") == "status":
                    shown["status"] = message["status"]
                    shown["state"] = message["status"].get("state")
                    status = message["status"]
                    if status.get("time_left_s") is not None:  # the HUD shows the time left
                        shown["trial_time_s"] = float(status["time_limit_s"]) - float(status["time_left_s"])

        async def send(axes, *, start: bool = False) -> None:
            nonlocal seq
            seq += 1
            await ws.send(json.dumps({"seq": seq, "axes": list(axes), "trigger": 0.0,
                                      "buttons": {"mode": False, "reset": False, "start": start}}))

        receiver = asyncio.create_task(receive())
        deadline = time.monotonic() + 90
        pressed_at = 0.0
        while shown["state"] != "running":
            assert time.monotonic() < deadline, f"the trial did not start (state {shown['state']!r})"
            press = shown["state"] == "ready" and time.monotonic() - pressed_at > 2.0
            await send((0.0, 0.0), start=press)
            pressed_at = time.monotonic() if press else pressed_at
            await asyncio.sleep(1 / 30)
        deadline = time.monotonic() + seconds + 30
        while shown["trial_time_s"] < seconds:
            assert time.monotonic() < deadline, f"the trial did not run on: {shown}"
            await send((0.3, 0.8))
            await asyncio.sleep(1 / 30)
        last = shown["trial_time_s"]
        receiver.cancel()
        return last


def test_kill_minus_nine_mid_trial_then_restart(tmp_path):
    port = free_port()
    db_url = f"sqlite:///{tmp_path / 'crash.db'}"
    base = f"http://127.0.0.1:{port}"
    proc, lines = start_serve(db_url, port, tmp_path, until="development admin login")
    try:
        (link_line,) = [line for line in lines if "participant link" in line]
        token = link_line.rsplit("/", 1)[1]
        pass_intro(base, token)
        shown_s = asyncio.run(drive_trial(base, token, seconds=3.6))
        # Still running: the server is killed with the participant mid-trial.
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL

    engine = make_engine(db_url)
    with make_session_factory(engine)() as db:
        assert db.scalars(select(Trial.status)).all() == ["running"]  # as the kill left it

    restarted, lines = start_serve(db_url, port, tmp_path, until="log in with your account")
    restarted.terminate()
    restarted.wait(timeout=60)
    assert "  trial attempts an earlier stop left running, now interrupted: 1" in lines
    assert any(line.startswith("  mode: production") for line in lines)  # the database is in use now

    with make_session_factory(engine)() as db:
        (trial,) = db.scalars(select(Trial)).all()
        assert (trial.step_key, trial.status, trial.end_reason) == ("practice.1", "interrupted", "server_stop")
        batches = db.scalars(select(TickBatch).where(TickBatch.trial_id == trial.id).order_by(TickBatch.seq)).all()
        assert [b.seq for b in batches] == list(range(len(batches)))
        t = np.concatenate([decode_batch(b.data)["t"] for b in batches])
        # Contiguous from the first tick, and at most the last second before the kill is missing.
        np.testing.assert_allclose(t, np.arange(1, len(t) + 1) / RATE_HZ, atol=1e-9)
        assert trial.duration_s == t[-1]
        assert shown_s - t[-1] <= 1.0 + 0.25, (shown_s, t[-1])
        assert db.scalar(select(Visit.end_reason)) == "server_stop"
    engine.dispose()

    out = tmp_path / "export"
    assert main(["export", "demo", "--db", db_url, "--out", str(out)]) == 0
    with open(out / "interrupted_trials.csv", newline="") as handle:
        (row,) = list(csv.DictReader(handle))
    assert row["attempt"] == "1" and float(row["duration_ticks_s"]) == t[-1]
    assert row["interruption"] == "server_stop"
