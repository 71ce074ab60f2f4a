"""Live sessions as Ray actors on a real multi-node cluster on this machine (``-m cluster``).

One module-scoped :class:`ray.cluster_utils.Cluster` on loopback: a head and one added node, each
declaring room for two sessions (``session_slots``), with a fast node health check so that a
killed node is noticed within seconds. This process joins it as a web server does; the apps under
test run with ``ray`` isolation. Checked: sessions spread over both nodes and a full cluster is
"busy"; a whole trial through the web server (input and viewer) over a Ray-hosted session; a
second web server reaching the session a first one created, which then dies (``kill -9``) without
ending the trial; a node killed mid-trial (the attempt interrupted with its stored ticks, the
participant resumes on another node).
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # before Ray is imported: a loopback cluster

ray = pytest.importorskip("ray", reason="the cluster extra is not installed")

from fastapi.testclient import TestClient  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402
from sqlalchemy import select  # noqa: E402

from server.cluster import sessions_on_cluster  # noqa: E402
from server.cluster.sessions import RaySession, session_exists  # noqa: E402
from server.commands.serve import prepare  # noqa: E402
from server.control.loop import Command  # noqa: E402
from server.core.config import Settings  # noqa: E402
from server.live.input import encode_input  # noqa: E402
from server.live.manager import SessionLimitError, SessionManager  # noqa: E402
from server.live.trial import TrialSpec  # noqa: E402
from server.services import runs  # noqa: E402
from server.services.enrolment import participant_by_token  # noqa: E402
from server.storage import upgrade  # noqa: E402
from server.storage.tables import TickBatch, Trial  # noqa: E402
from tests.e2e.support import build_app, create_study, free_port, make_settings  # noqa: E402
from tests.test_cluster import LOOPBACK, _descendants  # noqa: E402
from tests.test_crash_recovery import pass_intro as pass_intro_http  # noqa: E402
from tests.test_live_streaming import _viser_bytes  # noqa: E402
from server.web.runtime import participant_session_key  # noqa: E402
from tests.test_web_participant import ORIGIN, pass_intro, run_trial, status_until  # noqa: E402

pytestmark = pytest.mark.cluster

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "tests" / "e2e" / "protocol_e2e.yaml"
SLOTS = 2
NODE = {"num_cpus": 2, "object_store_memory": 100 * 1024**2, "node_ip_address": "127.0.0.1",
        "resources": {"session_slots": SLOTS}}
#: A dead node is noticed after about a second (Ray's default is about 15 s).
FAST_HEALTH_CHECK = {"health_check_initial_delay_ms": 0, "health_check_period_ms": 300,
                     "health_check_failure_threshold": 3}
SPEC = TrialSpec(key="t1", task="pick_place", map="cartesian_ms", time_limit_s=60.0, seed=3)


@pytest.fixture(scope="module")
def cluster():
    started = Cluster(initialize_head=True, head_node_args={
        **NODE, "include_dashboard": False, "_system_config": FAST_HEALTH_CHECK})
    try:
        started.add_node(**NODE)
        started.wait_for_nodes()
        ray.init(address=started.address, namespace="tests")
        yield started
    finally:
        if ray.is_initialized():
            ray.shutdown()
        started.shutdown()


def alive_nodes() -> set[str]:
    return {node["NodeID"] for node in ray.nodes() if node["Alive"]}


def wait_for(predicate, timeout_s: float = 30.0, what: str = "the condition"):
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def ray_app(settings: Settings):
    """The app under test with its live sessions as Ray actors on the cluster this process joined."""
    app = build_app(settings)
    app.state.live_isolation = "ray"
    return app


def trials_of(session_factory, participant_id: int) -> list[tuple]:
    with session_factory() as db:
        return db.execute(select(Trial.attempt, Trial.status, Trial.end_reason, Trial.id)
                          .where(Trial.participant_id == participant_id).order_by(Trial.id)).all()


def stored_ticks(session_factory, trial_id: int) -> tuple[int, float]:
    """(tick rows, trial time of the last one) stored for a trial."""
    with session_factory() as db:
        batches = db.scalars(select(TickBatch).where(TickBatch.trial_id == trial_id)).all()
        return sum(b.n_ticks for b in batches), max((b.t_end for b in batches), default=0.0)


@contextlib.contextmanager
def trial_ready(client, app, token: str):
    """The participant's intro passed and their input socket open on the first trial, ready:
    yields (socket, participant id, live session)."""
    pass_intro(client, token)
    with client.websocket_connect(f"/p/{token}/input", headers=ORIGIN) as ws:
        status_until(ws, lambda s: s["state"] == "ready", timeout_s=60)
        with app.state.session_factory() as db:
            participant_id = participant_by_token(db, token).id
        yield ws, participant_id, app.state.web.binding(participant_id).session


def start_trial(ws) -> None:
    """The start button, then wait until the trial runs."""
    ws.send_text(encode_input(1, (0, 0), start=True))
    ws.send_text(encode_input(2, (0, 0)))
    status_until(ws, lambda s: s["state"] == "running")


def closed_code(ws, timeout_s: float = 30.0) -> int | None:
    """The close code of a test client's websocket once the server closes it (its messages until
    then are read and dropped); None if it stays open for ``timeout_s``."""
    from starlette.websockets import WebSocketDisconnect

    code: list[int] = []

    def read() -> None:
        try:
            while True:
                ws.receive_json()
        except WebSocketDisconnect as closed:
            code.append(closed.code)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout_s)
    return code[0] if code else None


# ---- sessions on the cluster ---------------------------------------------------------------------


def test_sessions_spread_over_both_nodes_until_the_cluster_is_full(cluster):
    manager = SessionManager(isolation="ray", ray_session=functools.partial(RaySession, namespace="spread"))
    manager.start()
    try:
        sessions = [manager.get_or_create(f"p{i}", stream=True) for i in range(2 * SLOTS)]
        assert {s.node_id for s in sessions} == alive_nodes() and len(alive_nodes()) == 2
        for session in sessions:
            session.load(SPEC)
            assert session.snapshot().state == "ready" and session.scene_info().robot_name == "panda"
        # Every slot of both nodes is taken: the next participant is told the server is busy.
        with pytest.raises(SessionLimitError, match="full"):
            manager.get_or_create("one-too-many")
        assert "one-too-many" not in manager.keys()
        # The sessions' viewers (viser, one per actor) listen on loopback only, like the cluster.
        ours = _descendants(os.getpid())
        listening = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True, check=True).stdout.splitlines()
        sockets = [line for line in listening if {int(p) for p in re.findall(r"pid=(\d+)", line)} & ours]
        exposed = [line for line in sockets if not line.split()[3].startswith(LOOPBACK)]
        assert sockets and not exposed, "\n".join(exposed)
        # A connected session keeps 100 Hz on its node: its tick count follows the wall clock.
        first = sessions[0]
        first.connect()
        time.sleep(0.3)
        assert first.connected
        ticks_before, started = first.counters()["ticks"], time.monotonic()
        time.sleep(1.0)
        assert first.counters()["ticks"] - ticks_before == pytest.approx(100 * (time.monotonic() - started), rel=0.2)
    finally:
        manager.stop()
    wait_for(lambda: not session_exists("p0", "spread"), what="the stopped actors to go")


def test_a_ray_session_runs_a_trial_and_hands_on_its_ticks_and_result(cluster):
    results, chunks = [], []
    session = RaySession("trial", namespace="handle", on_trial_end=results.append, on_ticks=chunks.append)
    session.start()
    try:
        session.load(SPEC)
        session.connect()
        assert session.claim_input() is False  # nothing ran before
        session.start_trial()
        deadline = time.monotonic() + 2.5
        while time.monotonic() < deadline:
            session.input.submit(Command(axes=(0.0, 1.0)))
            time.sleep(0.02)
        q_moved = session.arm_q()
        session.end_trial()
        wait_for(lambda: session.snapshot().last_end is not None and session.snapshot().last_end.saved,
                 what="the result to be confirmed")
        (result,) = results
        assert result.end_reason == "participant" and not result.interrupted
        # Every tick went out once, as chunks while running and the rest with the result.
        total = sum(len(c.ticks["t"]) for c in chunks) + len(result.ticks["t"])
        assert [c.seq for c in chunks] == list(range(len(chunks))) and len(chunks) >= 2
        assert total == pytest.approx(result.duration_s * 100, abs=2)
        assert result.first_tick_batch == len(chunks)
        assert abs(q_moved - session.scene_info().q_home).max() > 0.01, "the input did not move the arm"
        # Stopping the handle mid-trial (the web server stops) still stores the interrupted attempt.
        session.load(SPEC)
        session.start_trial()
        wait_for(lambda: session.snapshot().state == "running", what="the second trial to run")
    finally:
        session.stop()
    assert [r.interruption for r in results] == [None, "server_stop"]
    assert not session_exists("trial", "handle")


# ---- through the web server ----------------------------------------------------------------------


def test_a_whole_trial_through_the_web_server_over_a_ray_hosted_session(cluster, tmp_path):
    settings = make_settings(tmp_path, ray_namespace="web")
    app = ray_app(settings)
    with TestClient(app) as client:
        (person,) = create_study(app, PROTOCOL, 1, "http://testserver")
        with trial_ready(client, app, person.token) as (ws, participant_id, session):
            assert isinstance(session, RaySession) and session.node_id in alive_nodes()
            # The viewer reaches the actor's loopback viser server only through the web server:
            # the scene comes down, the camera report goes up (viser then counts the viewer).
            import viser
            from viser import _messages

            with client.websocket_connect(f"/p/{person.token}/viewer", headers=ORIGIN,
                                          subprotocols=[f"viser-v{viser.__version__}"]) as viewer:
                assert isinstance(viewer.receive_bytes(), bytes)
                viewer.send_bytes(_viser_bytes(_messages.ViewerCameraMessage(
                    wxyz=(1.0, 0.0, 0.0, 0.0), position=(1.0, 0.0, 0.5), fov=1.0, near=0.01, far=100.0,
                    image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0))))
                wait_for(lambda: session.viewer_clients() == 1, 20, "viser to count the relayed viewer")
            run_trial(ws, seconds=1.5)
        (attempt, status, reason, trial_id), = trials_of(app.state.session_factory, participant_id)
        assert (attempt, status, reason) == (1, "completed", "participant")
        ticks, _ = stored_ticks(app.state.session_factory, trial_id)
        with app.state.session_factory() as db:
            duration = runs.trial_by_id(db, trial_id).duration_s
        assert ticks == pytest.approx(duration * 100, abs=2) and duration > 1.0


def _serve(db_url: str, port: int, address: str, namespace: str, cwd: Path) -> subprocess.Popen:
    """``teleop-study serve --ray`` in a process of its own (web server A)."""
    env = {key: value for key, value in os.environ.items() if not key.startswith("TELEOP_")}
    env.update(PYTHONPATH=str(ROOT), TELEOP_RAY_NAMESPACE=namespace)
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--db", db_url, "--port", str(port), "--no-demo",
         "--environment", "production", "--ray", address],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd, env=env,
    )
    lines: list[str] = []
    while not any("Ray actors on the cluster" in line for line in lines):
        line = proc.stdout.readline()
        assert line, "web server A exited:\n" + "\n".join(lines)
        lines.append(line.rstrip())
    wait_for(lambda: _healthy(f"http://127.0.0.1:{port}"), 60, "web server A to answer")
    threading.Thread(target=proc.stdout.read, daemon=True).start()  # keep its pipe drained
    return proc


def _healthy(base: str) -> bool:
    try:
        return httpx.get(f"{base}/api/health", timeout=1).status_code == 200
    except httpx.HTTPError:
        return False


class Driver:
    """A participant's input socket on web server A, sending the stick at 50 Hz until A dies."""

    def __init__(self, base: str, token: str) -> None:
        import websockets.sync.client

        self.socket = websockets.sync.client.connect(
            base.replace("http://", "ws://") + f"/p/{token}/input", additional_headers={"Origin": base})
        self.status: dict = {}
        self.seq = 0
        self.failed = threading.Event()
        threading.Thread(target=self._receive, daemon=True).start()

    def _receive(self) -> None:
        try:
            for text in self.socket:
                message = json.loads(text)
                if message.get("type") == "status":
                    self.status = message["status"]
        except Exception:  # noqa: BLE001 - the server died
            pass
        self.failed.set()

    def send(self, axes, *, start: bool = False) -> bool:
        self.seq += 1
        try:
            self.socket.send(encode_input(self.seq, axes, start=start))
            return True
        except Exception:  # noqa: BLE001 - the server died
            return False


def test_a_second_web_server_reaches_the_session_and_a_dead_first_one_does_not_end_the_trial(
        cluster, tmp_path, postgres_url):
    upgrade(postgres_url)
    settings = Settings(database_url=postgres_url, data_dir=tmp_path, ray_namespace="failover",
                        public_base_url="http://testserver")
    app_b = ray_app(settings)
    port = free_port()
    base_a = f"http://127.0.0.1:{port}"
    with TestClient(app_b) as client_b:
        (person,) = create_study(app_b, PROTOCOL, 1, "http://testserver")
        server_a = _serve(postgres_url, port, cluster.address, "failover", tmp_path)
        try:
            pass_intro_http(base_a, person.token)
            driver = Driver(base_a, person.token)
            wait_for(lambda: driver.status.get("state") == "ready", 60, "the trial to be ready on A")
            driver.send((0, 0), start=True)
            driver.send((0, 0))
            wait_for(lambda: driver.status.get("state") == "running" or (driver.send((0, 0)) and False), 30,
                     "the trial to run on A")
            started = time.monotonic()
            while time.monotonic() - started < 1.5:  # a second and a half of trial time on A
                driver.send((0.3, 0.8))
                time.sleep(0.02)
        finally:
            server_a.send_signal(signal.SIGKILL)
            server_a.wait(10)
        with app_b.state.session_factory() as db:
            participant_id = participant_by_token(db, person.token).id
        assert session_exists(f"participant:{participant_id}", "failover"), "A's death ended the session"
        # A web server that (re)starts meanwhile leaves the attempt alone: its session runs.
        prepared = prepare(settings, demo=False, still_running=sessions_on_cluster(
            cluster.address, "failover", participant_session_key))
        assert prepared.interrupted == 0
        # The participant's page reconnects, now to web server B: the same session, the trial on.
        with client_b.websocket_connect(f"/p/{person.token}/input", headers=ORIGIN) as ws:
            status = status_until(ws, lambda s: s["state"] in ("running", "ended", "ready"), timeout_s=30)
            assert status["state"] == "running", status.get("last_end")
            binding = app_b.state.web.binding(participant_id)
            assert binding.session.joined and binding.trial_id is not None
            seq = 10_000
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                seq += 1
                ws.send_text(encode_input(seq, (0.3, 0.8)))
                time.sleep(0.02)
            ws.send_text(encode_input(seq + 1, (0, 0), start=True))  # finish
            status_until(ws, lambda s: s.get("last_end", {}).get("saved"), timeout_s=30)
        ((attempt, state, reason, trial_id),) = trials_of(app_b.state.session_factory, participant_id)
        assert (attempt, state, reason) == (1, "completed", "participant")
        ticks, last = stored_ticks(app_b.state.session_factory, trial_id)
        with app_b.state.session_factory() as db:
            duration = runs.trial_by_id(db, trial_id).duration_s
        # Every tick of the attempt is stored, those run while A served it included.
        assert duration > 2.5 and ticks == pytest.approx(duration * 100, abs=2)


def test_a_node_lost_mid_trial_interrupts_the_attempt_and_the_participant_resumes_on_another_node(
        cluster, tmp_path):
    doomed = cluster.add_node(**{**NODE, "resources": {"session_slots": 1, "site": 1}})
    cluster.wait_for_nodes()
    settings = make_settings(tmp_path, ray_namespace="lost", ray_session_resources={"site": 1})
    app = ray_app(settings)
    with TestClient(app) as client:
        (person,) = create_study(app, PROTOCOL, 1, "http://testserver")
        with trial_ready(client, app, person.token) as (ws, participant_id, first):
            assert first.node_id == doomed.node_id
            start_trial(ws)
            started, seq = time.monotonic(), 3
            while time.monotonic() - started < 2.3:
                seq += 1
                ws.send_text(encode_input(seq, (0.0, 1.0)))
                time.sleep(0.02)
            cluster.remove_node(doomed, allow_graceful=False)
            # The page is told, in words, and offered to try again.
            deadline = time.monotonic() + 60
            while True:
                message = ws.receive_json()
                if message["type"] == "lost":
                    break
                assert time.monotonic() < deadline, "the page was never told"
            assert "saved" in message["message"] and "Try again" in message["message"]
        (attempt, state, reason, trial_id), = wait_for(
            lambda: [t for t in trials_of(app.state.session_factory, participant_id) if t[1] != "running"],
            30, "the attempt to be flagged")
        assert (attempt, state, reason) == (1, "interrupted", "node_lost")
        ticks, last = stored_ticks(app.state.session_factory, trial_id)
        assert ticks >= 100, "the acknowledged ticks were lost"
        with app.state.session_factory() as db:
            assert runs.trial_by_id(db, trial_id).duration_s == pytest.approx(last)
        # Another node with room joins; the participant's "Try again" (a reload) resumes there.
        spare = cluster.add_node(**{**NODE, "resources": {"session_slots": 1, "site": 1}})
        cluster.wait_for_nodes()
        assert "Practice" in client.get(f"/p/{person.token}").text
        with client.websocket_connect(f"/p/{person.token}/input", headers=ORIGIN) as ws:
            run_trial(ws, seconds=0.5)
            second = app.state.web.binding(participant_id).session
        assert second is not first and second.node_id == spare.node_id
        assert [t[:3] for t in trials_of(app.state.session_factory, participant_id)] == [
            (1, "interrupted", "node_lost"), (2, "completed", "participant")]
    cluster.remove_node(spare)


def test_a_second_window_on_another_web_server_takes_over_as_on_one_server(cluster, tmp_path):
    """Both web servers alive: a window opened through B interrupts the trial running under A's
    window (kept, flagged, repeated) and A's window is told it is open elsewhere."""
    settings = make_settings(tmp_path, ray_namespace="windows")
    app_a, app_b = ray_app(settings), ray_app(settings)
    with TestClient(app_a) as client_a, TestClient(app_b) as client_b:
        (person,) = create_study(app_a, PROTOCOL, 1, "http://testserver")
        with trial_ready(client_a, app_a, person.token) as (ws_a, participant_id, _):
            start_trial(ws_a)
            with client_b.websocket_connect(f"/p/{person.token}/input", headers=ORIGIN) as ws_b:
                status = status_until(ws_b, lambda s: s["state"] == "ready", timeout_s=60)
                assert status["key"] == "practice.1"
                assert closed_code(ws_a) == 4001
                assert [t[:2] for t in trials_of(app_b.state.session_factory, participant_id)] == [(1, "interrupted")]
                start_trial(ws_b)
                for seq in range(3, 20):
                    ws_b.send_text(encode_input(seq, (0.0, 1.0)))
                    time.sleep(0.02)
                ws_b.send_text(encode_input(20, (0, 0), start=True))
                status_until(ws_b, lambda s: s.get("last_end", {}).get("saved"))
        assert [t[:2] for t in trials_of(app_b.state.session_factory, participant_id)] == [
            (1, "interrupted"), (2, "completed")]


def test_an_attempt_whose_session_runs_nowhere_is_swept_and_a_running_one_is_not(cluster, tmp_path):
    """A trial whose web server died, and whose participant never came back before the session
    stopped, is flagged by any web server's sweep; a trial whose session runs is left alone."""
    settings = make_settings(tmp_path, ray_namespace="sweep")
    app = ray_app(settings)
    with TestClient(app) as client:
        live, orphan = create_study(app, PROTOCOL, 2, "http://testserver")
        with trial_ready(client, app, live.token) as (ws, live_id, _session):
            start_trial(ws)
            # The other participant's attempt was begun through a web server that has gone with
            # its session: a running row, no actor.
            with app.state.session_factory() as db:
                participant = participant_by_token(db, orphan.token)
                runs.complete_step(db, participant, "consent", idempotency_key="k-consent-orphan")
                runs.complete_step(db, participant, "instructions", idempotency_key="k-instructions-orphan")
                orphaned = runs.begin_trial(db, participant, "practice.1", idempotency_key="k-trial-orphan").id
            assert app.state.web.session_runs_anywhere is not None
            assert app.state.web.sweep_orphaned() == [orphaned]
            assert app.state.web.sweep_orphaned() == []
            assert trials_of(app.state.session_factory, live_id)[0][1] == "running"
            with app.state.session_factory() as db:
                assert (runs.trial_by_id(db, orphaned).status, runs.trial_by_id(db, orphaned).end_reason) == (
                    "interrupted", "session_lost")
