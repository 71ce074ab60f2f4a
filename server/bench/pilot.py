"""Benchmark of the realtime pilot: ``teleop-study serve`` in a process of its own, loaded by
concurrent simulated participants (:func:`server.pilot.realtime.run_realtime_pilot`).

The pilot reports the server's own tick record of every trial and the input → pose latencies; this
module only starts and stops the server around it (``teleop-study bench-pilot``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from server.bench.live import free_port
from server.core.config import SHIPPED_CHECKPOINT_DIR
from server.pilot.realtime import RealtimePilotError, run_realtime_pilot


def benchmark(
    protocol_path: str | Path, *, participants: int, seed: int = 0, checkpoint_dir: Path | None = None, log=None,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Start ``teleop-study serve`` in a process of its own, on a fresh SQLite database in a
    temporary directory and a free port, run a realtime pilot of ``participants`` against it, stop
    it, and return the pilot's summary and load figures. With ``ray_address`` the server runs its
    live sessions on that cluster (``serve --ray``)."""
    with tempfile.TemporaryDirectory(prefix="teleop-pilot-bench-") as tmp:
        port = free_port()
        db_url = f"sqlite:///{Path(tmp) / 'bench.db'}"
        server_url = f"http://127.0.0.1:{port}"
        command = [sys.executable, "-m", "server.cli", "serve", "--db", db_url, "--port", str(port), "--no-demo",
                   "--environment", "production", "--max-sessions", str(max(participants, 1)), "--log-level", "error"]
        if ray_address is not None:
            command += ["--ray", ray_address]
        server = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                  env={**os.environ, "TELEOP_DATA_DIR": tmp})
        try:
            deadline = time.monotonic() + 60
            while True:
                if server.poll() is not None:
                    raise RealtimePilotError(f"the benchmark server exited: {server.stderr.read()[-2000:]}")
                try:
                    httpx.get(f"{server_url}/p/none", timeout=2.0)
                    break
                except httpx.HTTPError:
                    if time.monotonic() > deadline:
                        raise RealtimePilotError("the benchmark server did not start within 60 s") from None
                    time.sleep(0.2)
            report = run_realtime_pilot(
                protocol_path, participants=participants, seed=seed, db_url=db_url, server_url=server_url,
                checkpoint_dir=checkpoint_dir or SHIPPED_CHECKPOINT_DIR, log=log,
            )
        finally:
            server.send_signal(signal.SIGINT)
            try:
                server.wait(30)
            except subprocess.TimeoutExpired:
                server.kill()
    return {
        "protocol": str(protocol_path),
        "participants": participants,
        "success_by_condition": report.success_by_condition,
        "load": report.load,
    }
