"""Benchmarks of live teleoperation: streaming cost, concurrent sessions at 100 Hz, input latency.

All three run the real code paths. The concurrency and latency benchmarks start the whole web
application (``create_app`` on a fresh SQLite database in a temporary directory, served by uvicorn
on a free loopback port) and drive it from a separate *client process* that behaves like browsers:
per participant, one viewer websocket through the web server's proxy (frames are received and, for
latency, decoded) and one input websocket sending the stick at 30 messages per second.

* :func:`stream_cost`: the cost on the simulation thread of pushing one frame of poses, for the
  instanced batches the server uses and, as the "before" figure, for one viser handle per geom.
* :func:`concurrency`: ``n`` sessions at once; per session the real-time factor, the missed-tick
  fraction and the streaming cost over a measured window after a warm-up.
* :func:`latency`: the time from the input message that moves the stick off rest to the pose frame
  that it causes, measured at the server (received → frame pushed to viser and flushed) and at the
  client on loopback (sent → frame received through the proxy).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import random
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from server.live.geometry import scene_batches
from server.live.measure import load_average, miss_bursts, percentiles, process_cpu_s, thread_cpu_s
from server.live.ticker import SHARED_NAME
from server.live.streaming import SceneStreamer, quiet_viser
from server.sim.scene import Scene

#: A one-block protocol with long trials, so that a trial never ends during a measurement.
BENCH_PROTOCOL = """
schema_version: 1
name: live_bench
title: Live benchmark
robot: panda
seed: 1
consent: Benchmark.
instructions: Benchmark.
blocks:
  - id: main
    task: {task}
    conditions:
      - map: cartesian_ms
        n_modes: 3
    test: {{trials: 1, time_limit_s: 3600}}
"""


# ---- streaming cost ------------------------------------------------------------------------------


class PerGeomStreamer:
    """The "before" design: one viser handle per drawn geom, two property sets per geom per frame."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        import viser

        with quiet_viser():
            self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.data = data
        self.handles = []
        for batch in scene_batches(model):
            positions, wxyzs = batch.positions(data), batch.wxyzs(data)
            for i in range(len(batch)):
                name = f"/geom_{batch.name.strip('/').replace('/', '_')}_{i}"
                color = tuple(int(c) for c in batch.colors[i])
                sx, sy, sz = (float(v) for v in batch.scales[i])
                if batch.kind == "box":
                    handle = self.server.scene.add_box(name, color=color, dimensions=(2 * sx, 2 * sy, 2 * sz),
                                                       position=positions[i], wxyz=wxyzs[i])
                elif batch.kind == "sphere":
                    handle = self.server.scene.add_icosphere(name, radius=sx, color=color,
                                                             position=positions[i], wxyz=wxyzs[i])
                else:
                    handle = self.server.scene.add_cylinder(name, radius=sx, height=2 * sz, color=color,
                                                            position=positions[i], wxyz=wxyzs[i])
                if batch.dynamic:
                    self.handles.append((handle, batch, i))

    def push(self) -> float:
        started = time.perf_counter()
        cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        with self.server.atomic():
            for handle, batch, i in self.handles:
                if batch.name not in cache:
                    cache[batch.name] = (batch.positions(self.data), batch.wxyzs(self.data))
                positions, wxyzs = cache[batch.name]
                handle.position = positions[i]
                handle.wxyz = wxyzs[i]
        self.server.flush()
        return time.perf_counter() - started

    def stop(self) -> None:
        with quiet_viser():
            self.server.stop()


def stream_cost(*, task: str = "pick_place", frames: int = 1000, seed: int = 0) -> dict[str, Any]:
    """Per-frame streaming cost of both designs on one scene whose arm moves every frame."""
    scene = Scene(task)
    scene.reset(seed)
    model, data = scene.model, scene.data
    arm = scene.handles.arm_qpos_adr
    results: dict[str, Any] = {"task": task, "frames": frames, "load_average": load_average()}
    n_dynamic = sum(len(b) for b in scene_batches(model) if b.dynamic)
    results["moving_instances"] = n_dynamic
    for name, factory in (("per_geom", PerGeomStreamer), ("batched", None)):
        if factory is None:
            streamer = SceneStreamer(model, data)
            streamer.start()
        else:
            streamer = factory(model, data)
        samples = []
        for frame in range(frames + 50):
            data.qpos[arm] = scene.robot.q_home + 0.2 * math.sin(frame / 20.0)
            mujoco.mj_kinematics(model, data)
            elapsed = streamer.push()
            if frame >= 50:  # warm-up frames excluded
                samples.append(elapsed)
        streamer.stop()
        results[name] = percentiles(samples)
        if name == "per_geom":
            results[name]["handles"] = len(streamer.handles)
        else:
            results[name]["handles"] = len(streamer.dynamic)
    return results


# ---- the served application and its simulated browsers -------------------------------------------


@dataclass
class Served:
    app: Any
    server: Any
    thread: threading.Thread
    url: str
    tokens: list[str]
    tmp: tempfile.TemporaryDirectory


def free_port() -> int:
    """A TCP port on the loopback interface that is free now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(n_participants: int, *, task: str, max_sessions: int, same_origin_viewer: bool = False,
           isolation: str = "process", per_process: int = 1, realtime_priority: int | None = None) -> Served:
    """A migrated temporary database, a study with ``n_participants`` past their consent, and the
    app on a free port (with ``same_origin_viewer``, the viewer is served from the pages' origin;
    ``isolation`` is the live sessions', ``ray`` on the cluster this process joined; ``per_process``
    the sessions one process hosts; ``realtime_priority`` the sessions' ``live_realtime_priority``,
    None for the setting's)."""
    import uvicorn

    from server.api.app import WS_PER_MESSAGE_DEFLATE, create_app
    from server.core.config import Settings
    from server.protocols import parse_protocol
    from server.services import enrolment, runs, studies
    from server.storage import upgrade
    tmp = tempfile.TemporaryDirectory(prefix="teleop-live-bench-")
    url = f"sqlite:///{Path(tmp.name) / 'bench.db'}"
    upgrade(url)
    port = free_port()
    base_url = f"http://127.0.0.1:{port}"
    chosen = {} if realtime_priority is None else {"live_realtime_priority": realtime_priority}
    settings = Settings(database_url=url, data_dir=Path(tmp.name), port=port,
                        viewer_base_url=base_url if same_origin_viewer else None, **chosen)
    app = create_app(settings)
    app.state.max_live_sessions = max_sessions  # read when the app's lifespan starts
    app.state.live_isolation = isolation
    app.state.live_sessions_per_process = per_process
    source = BENCH_PROTOCOL.format(task=task)
    protocol = parse_protocol(source)
    with app.state.session_factory() as db:
        study = studies.create_study(db, protocol, source, actor="bench")
        people = enrolment.enroll(db, study, n_participants, actor="bench", base_url=settings.base_url)
        for person in people:
            participant = enrolment.participant_by_token(db, person.token)
            for step in ("consent", "instructions"):
                runs.complete_step(db, participant, step, idempotency_key=f"bench-{step}-{person.participant}")
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error", lifespan="on",
                            ws_per_message_deflate=WS_PER_MESSAGE_DEFLATE)  # as ``serve`` runs it
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline:
            raise RuntimeError("the benchmark server did not start")
        time.sleep(0.05)
    return Served(app, server, thread, f"http://127.0.0.1:{port}", [p.token for p in people], tmp)


def _stop(served: Served) -> None:
    served.server.should_exit = True
    served.thread.join(30)
    served.tmp.cleanup()


class _ClientProcess:
    """The simulated browsers, in their own Python process (``python -m server.bench.live``), so
    that they do not share the server's interpreter lock. Prints its result as JSON."""

    def __init__(self, base_url: str, tokens: list[str], *, seconds: float, mode: str, probes: int) -> None:
        import subprocess
        import sys

        arguments = json.dumps({"base_url": base_url, "tokens": tokens, "seconds": seconds, "mode": mode,
                                "probes": probes})
        self.process = subprocess.Popen(
            [sys.executable, "-m", "server.bench.live", arguments], stdout=subprocess.PIPE, text=True
        )

    def alive(self) -> bool:
        return self.process.poll() is None

    def result(self, timeout_s: float) -> dict[str, Any]:
        out, _ = self.process.communicate(timeout=timeout_s)
        lines = [line for line in out.splitlines() if line.startswith("{")]
        return json.loads(lines[-1]) if lines else {}


async def _clients(base_url: str, tokens: list[str], seconds: float, mode: str, probes: int) -> dict[str, Any]:
    import viser
    import websockets.asyncio.client

    from server.live.frames import decode_frame, pose_updates
    from server.live.input import encode_input

    ws_base = base_url.replace("http", "ws", 1)
    headers = {"Origin": base_url}
    protocol = f"viser-v{viser.__version__}"
    frames_received = [0] * len(tokens)
    viewing = [asyncio.Event() for _ in tokens]  # a viewer has its scene (the first frame came)
    stop = asyncio.Event()
    arm_moved = asyncio.Event()
    probe_armed = [False]

    async def viewer(index: int, token: str) -> None:
        last: dict[str, np.ndarray] = {}
        async with websockets.asyncio.client.connect(
            f"{ws_base}/p/{token}/viewer", subprotocols=[protocol], additional_headers=headers,
            max_size=None, compression=None,
        ) as ws:
            # viser counts a viewer once it reports its camera.
            camera = {"type": "ViewerCameraMessage", "wxyz": [1, 0, 0, 0], "position": [2, -1, 1],
                      "image_height": 600, "image_width": 800, "fov": 0.9, "near": 0.01, "far": 100.0,
                      "look_at": [0.3, 0, 0.1], "up_direction": [0, 0, 1]}
            import msgspec

            await ws.send(msgspec.msgpack.encode(camera))
            while not stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.5)
                except asyncio.TimeoutError:
                    continue
                frames_received[index] += 1
                viewing[index].set()
                if mode != "latency":
                    continue
                for name, props in pose_updates(decode_frame(frame)).items():
                    positions = props.get("batched_positions")
                    if positions is None or not name.startswith("/dynamic"):
                        continue
                    previous = last.get(name)
                    last[name] = positions.copy()
                    if (probe_armed[0] and previous is not None and previous.shape == positions.shape
                            and np.abs(positions - previous).max() > 1e-4):
                        arm_moved.set()

    async def driver(index: int, token: str) -> dict[str, Any]:
        async with websockets.asyncio.client.connect(
            f"{ws_base}/p/{token}/input", additional_headers=headers
        ) as ws:
            async def drain() -> None:
                while True:
                    await ws.recv()

            drainer = asyncio.create_task(drain())
            await asyncio.sleep(1.0)
            seq = 0

            async def send(axes, start=False) -> float:
                nonlocal seq
                seq += 1
                sent = time.perf_counter()
                await ws.send(encode_input(seq, axes, start=start))
                return sent

            await send((0, 0), start=True)
            await send((0, 0))
            latencies = []
            if mode == "latency":
                rng = random.Random(index)
                for _ in range(probes):
                    rest_until = time.perf_counter() + 0.6 + rng.random() * 0.05
                    while time.perf_counter() < rest_until:  # at rest, as an idle stick sends
                        await send((0, 0))
                        await asyncio.sleep(1 / 30)
                    await asyncio.sleep(rng.random() / 30)  # a random phase against the ticks
                    arm_moved.clear()
                    probe_armed[0] = True
                    sent = await send((0.0, 1.0))
                    deadline = sent + 1.0
                    detected = None
                    while time.perf_counter() < deadline:
                        try:
                            await asyncio.wait_for(arm_moved.wait(), 1 / 30)
                            detected = time.perf_counter()
                            break
                        except asyncio.TimeoutError:
                            await send((0.0, 1.0))
                    probe_armed[0] = False
                    if detected is not None:
                        latencies.append(detected - sent)
                    moving_until = time.perf_counter() + 0.1
                    while time.perf_counter() < moving_until:
                        await send((0.0, -1.0))  # back towards where it came from
                        await asyncio.sleep(1 / 30)
            else:
                end = time.perf_counter() + seconds
                t0 = time.perf_counter()
                while time.perf_counter() < end:
                    t = time.perf_counter() - t0 + index
                    await send((0.7 * math.sin(1.3 * t), 0.7 * math.sin(0.7 * t)))
                    await asyncio.sleep(1 / 30)
            drainer.cancel()
            return {"latencies_s": latencies}

    viewers = [asyncio.create_task(viewer(i, t)) for i, t in enumerate(tokens)]
    # The inputs open once every viewer has its scene: a session is created once, by the viewer
    # (an input socket opening while the viewer's session is still starting would start another).
    with contextlib.suppress(asyncio.TimeoutError):
        await asyncio.wait_for(asyncio.gather(*(v.wait() for v in viewing)), 60)
    await asyncio.sleep(0.5)
    drivers = await asyncio.gather(*(driver(i, t) for i, t in enumerate(tokens)))
    stop.set()
    await asyncio.gather(*viewers, return_exceptions=True)
    return {"frames_received": frames_received, "latencies_s": [x for d in drivers for x in d["latencies_s"]]}


def _run_clients(served: Served, tokens: list[str], *, seconds: float, mode: str, probes: int = 0) -> _ClientProcess:
    return _ClientProcess(served.url, tokens, seconds=seconds, mode=mode, probes=probes)


def _session_counters(app) -> dict[str, tuple[int, int, float, float, int]]:
    out = {}
    for key, session in app.state.live.sessions().items():
        c = session.counters()
        out[key] = (c["ticks"], c["missed"], c["wall_s"], c["stream_total_s"], c["stream_frames"])
    return out


def _session_pids(app) -> dict[str, int]:
    """The process each session runs in, for the sessions in processes of this machine."""
    out = {}
    for key, session in app.state.live.sessions().items():
        pid = getattr(session, "pid", None)
        if pid is not None:
            out[key] = pid
    return out


def _process_cpu(pids: dict[str, int]) -> dict[int, float]:
    """CPU seconds used so far by each of the sessions' processes."""
    out = {}
    for pid in set(pids.values()):
        cpu = process_cpu_s(pid)
        if cpu is not None:
            out[pid] = cpu
    return out


def _thread_role(name: str, session_id: str = "") -> str:
    """What a thread does, from its name (the parts of a name that differ per session dropped)."""
    if (session_id and name == f"live-{session_id[:8]}") or name == SHARED_NAME:
        return "simulation"
    if name.startswith("live-pipe"):
        return "session pipes"
    if name.startswith("live-results"):
        return "results"
    if name.startswith("AnyIO worker"):
        return "request threads"
    if name == "Thread-1 (<lambda>)" or name.endswith("(<lambda>)"):
        return "viser event loop"  # the thread viser's server starts for its asyncio loop
    if name.endswith("(run)"):
        return "uvicorn event loop"
    return name


def _roles(threads: dict[str, float], session_id: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    for name, seconds in threads.items():
        role = _thread_role(name, session_id)
        out[role] = out.get(role, 0.0) + seconds
    return out


def _session_threads(app) -> dict[int | str, dict[str, float]]:
    """Each session process's CPU time [s] by thread role (for sessions that report it), keyed by
    process id (by session for sessions without one)."""
    out = {}
    for key, session in app.state.live.sessions().items():
        process = getattr(session, "pid", None) or key
        if hasattr(session, "thread_cpu_s") and process not in out:
            out[process] = _roles(session.thread_cpu_s(), session.session_id)
    return out


def _miss_bursts(app, start: float, end: float) -> dict[str, Any] | None:
    """When the sessions' missed ticks of the window fell (:func:`miss_bursts`), for the sessions
    that report them (None when none does)."""
    times = {}
    for key, session in app.state.live.sessions().items():
        if hasattr(session, "missed_tick_times"):
            times[key] = [t for t in session.missed_tick_times() if start <= t <= end]
    return miss_bursts(times, start=start) if times else None


def _role_cores(before: dict[str, float], after: dict[str, float], wall_s: float) -> dict[str, float]:
    return {role: round((after[role] - before.get(role, 0.0)) / wall_s, 4) for role in sorted(after)}


def _cores(before: dict[str, float], after: dict[str, float], wall_s: float) -> dict[str, float]:
    """CPU seconds per wall second of each key present at both readings."""
    return {key: (after[key] - before[key]) / wall_s for key in after if key in before}


def _spread(values: list[float]) -> dict[str, float] | None:
    """Mean, min and max of ``values`` (None for none)."""
    if not values:
        return None
    return {"mean": round(float(np.mean(values)), 4), "min": round(min(values), 4), "max": round(max(values), 4)}


def machine_physics_p50_us(task: str = "pick_place") -> float:
    """The median time [µs] of one tick's physics substeps of ``task`` run flat out here: the
    machine's speed, which on a shared virtual machine moves by half from one day to the next
    (benchmarks/README.md); ``teleop-study bench``'s ``physics_p50_us``."""
    from server.bench.control import run_bench

    return run_bench(task=task, robot=None, map_name="joint_ms", seconds=3.0, paced=False)["physics_p50_us"]


def concurrency(n_sessions: int, *, seconds: float = 20.0, warmup_s: float = 4.0, task: str = "pick_place",
                isolation: str = "process", per_process: int = 1,
                realtime_priority: int | None = None) -> dict[str, Any]:
    """Run ``n_sessions`` participants at once through the whole stack; per-session timing.

    A session *holds 100 Hz* when its real-time factor is within 1.00 ± 0.01 and fewer than 0.1%
    of its ticks missed their deadline, over the measured window. With ``per_process`` above 1
    the sessions share processes (:class:`~server.live.worker.HostPool`); a session's CPU is then
    its process's shared out by ticks. ``machine_physics_p50_us`` is this machine's speed at the
    start: the task's physics substeps of a tick run flat out in this process (as ``teleop-study
    bench`` times them), before any session starts. ``realtime_priority`` is the sessions'
    ``live_realtime_priority`` (None: the setting's); ``realtime_sessions`` counts those whose
    simulation thread got ``SCHED_FIFO``.
    """
    machine_physics_us = machine_physics_p50_us(task)
    served = _serve(n_sessions, task=task, max_sessions=max(n_sessions, 1), isolation=isolation,
                    per_process=per_process, realtime_priority=realtime_priority)
    try:
        clients = _run_clients(served, served.tokens, seconds=warmup_s + seconds + 1.5, mode="load")
        deadline = time.monotonic() + 120  # the viewers first, then the inputs: slow on a loaded machine
        while len([s for s in served.app.state.live.sessions().values() if s.snapshot().running]) < n_sessions:
            if time.monotonic() > deadline or not clients.alive():
                raise RuntimeError("the simulated participants did not all start their trials")
            time.sleep(0.1)
        time.sleep(warmup_s)
        before = _session_counters(served.app)
        load_before = load_average()
        threads_before, server_threads_before = _session_threads(served.app), _roles(thread_cpu_s())
        pids = _session_pids(served.app)
        process_cpu_before = _process_cpu(pids)
        client_cpu_before = process_cpu_s(clients.process.pid)
        cpu_before, wall_before, epoch_before = time.process_time(), time.perf_counter(), time.time()
        time.sleep(seconds)
        window_s = time.perf_counter() - wall_before
        epoch_after = time.time()
        server_cpu_cores = (time.process_time() - cpu_before) / window_s
        process_cores = _cores(process_cpu_before, _process_cpu(pids), window_s)
        client_cpu_after = process_cpu_s(clients.process.pid)
        server_threads = _role_cores(server_threads_before, _roles(thread_cpu_s()), window_s)
        threads_after = _session_threads(served.app)
        after = _session_counters(served.app)
        # A process's figures shared out over its sessions by the ticks each made in the window.
        process_ticks: dict[int, int] = {}
        for key, pid in pids.items():
            if key in after:
                process_ticks[pid] = process_ticks.get(pid, 0) + after[key][0] - before.get(key, (0,))[0]
        in_process = {pid: sum(1 for p in pids.values() if p == pid) for pid in process_ticks}
        session_cores = {key: process_cores[pid] * (after[key][0] - before.get(key, (0,))[0]) / process_ticks[pid]
                         for key, pid in pids.items() if pid in process_cores and key in after and process_ticks[pid]}
        session_threads = [{role: cores / in_process.get(k, 1) for role, cores in
                            _role_cores(threads_before[k], threads_after[k], window_s).items()}
                           for k in threads_after if k in threads_before]
        bursts = _miss_bursts(served.app, epoch_before, epoch_after)
        received = clients.result(timeout_s=60)
        per_session = []
        for key, (ticks1, missed1, wall1, stream1, frames1) in after.items():
            ticks0, missed0, wall0, stream0, frames0 = before.get(key, (0, 0, 0.0, 0.0, 0))
            ticks, missed, wall = ticks1 - ticks0, missed1 - missed0, wall1 - wall0
            rtf = ticks * 0.01 / wall if wall > 0 else float("nan")
            frames = frames1 - frames0
            per_session.append({
                "session": key,
                "ticks": ticks,
                "real_time_factor": round(rtf, 4),
                "missed_fraction": round(missed / ticks, 5) if ticks else None,
                "stream_ms_per_frame": round(1000 * (stream1 - stream0) / frames, 3) if frames else None,
                "holds_100hz": bool(ticks and abs(rtf - 1.0) <= 0.01 and missed / ticks < 0.001),
                "cpu_cores": round(session_cores[key], 4) if key in session_cores else None,
                # Per tick, the figure holds when a starved session ticks less than 100 times a second.
                "cpu_ms_per_tick": round(1000 * session_cores[key] * window_s / ticks, 4)
                if key in session_cores and ticks else None,
            })
        return {
            "sessions": n_sessions,
            "task": task,
            "seconds": seconds,
            "load_average_before": load_before,
            "load_average_after": load_average(),
            "machine_physics_p50_us": machine_physics_us,
            "server_process_cpu_cores": round(server_cpu_cores, 3),
            "sessions_per_process": per_process,
            "realtime_priority": served.app.state.web.settings.live_realtime_priority,
            "realtime_sessions": sum(bool(s.counters().get("realtime")) for s in served.app.state.live.sessions().values()),
            "processes": len(process_cores),
            "process_cpu_cores": _spread(list(process_cores.values())),
            "session_process_cpu_cores": _spread(list(session_cores.values())),
            "session_process_cpu_ms_per_tick": _spread([s["cpu_ms_per_tick"] for s in per_session
                                                        if s["cpu_ms_per_tick"] is not None]),
            "session_thread_cpu_cores": {role: round(float(np.mean([t.get(role, 0.0) for t in session_threads])), 4)
                                         for role in sorted({r for t in session_threads for r in t})},
            "server_thread_cpu_cores": server_threads,
            "client_process_cpu_cores": round((client_cpu_after - client_cpu_before) / window_s, 3)
            if client_cpu_before is not None and client_cpu_after is not None else None,
            "holding_100hz": sum(s["holds_100hz"] for s in per_session),
            "all_hold": all(s["holds_100hz"] for s in per_session) and len(per_session) == n_sessions,
            "worst_real_time_factor": min((s["real_time_factor"] for s in per_session), default=None),
            "worst_missed_fraction": max((s["missed_fraction"] or 0 for s in per_session), default=None),
            "mean_stream_ms_per_frame": round(float(np.mean([s["stream_ms_per_frame"] or 0 for s in per_session])), 3),
            "missed_tick_bursts": bursts,
            "window_started_at": round(epoch_before, 3),  # wall clock [s]: where the bursts' at_s count from
            "viewer_frames_received": received.get("frames_received"),
            "per_session": per_session,
        }
    finally:
        _stop(served)


def latency(*, probes: int = 100, load_sessions: int = 0, task: str = "pick_place",
            isolation: str = "process", realtime_priority: int | None = None) -> dict[str, Any]:
    """Input-message → pose-update latency, at the server and at the client, on loopback.

    Args:
        probes: Number of moves from rest to time.
        load_sessions: Other participants driving their own sessions at the same time.
        task: The scene.
        isolation: The live sessions' (``ray``: on the cluster this process joined).
        realtime_priority: The sessions' ``live_realtime_priority`` (None: the setting's).
    """
    served = _serve(1 + load_sessions, task=task, max_sessions=1 + load_sessions, isolation=isolation,
                    realtime_priority=realtime_priority)
    try:
        load = None
        if load_sessions:
            duration = probes * 0.85 + 10
            load = _run_clients(served, served.tokens[1:], seconds=duration, mode="load")
        clients = _run_clients(served, served.tokens[:1], seconds=0, mode="latency", probes=probes).result(
            timeout_s=probes * 3 + 60
        )
        if load is not None:
            load.result(timeout_s=probes * 2 + 60)
        session = next(s for k, s in served.app.state.live.sessions().items() if k.endswith(":1"))
        server_side = session.counters()["latencies_s"]
        return {
            "task": task,
            "probes": probes,
            "load_sessions": load_sessions,
            "realtime_priority": served.app.state.web.settings.live_realtime_priority,
            "load_average": load_average(),
            "server_input_to_pose_push": percentiles(server_side),
            "client_send_to_frame_received": percentiles(clients.get("latencies_s", [])),
            "tick_rate_hz": session.rate_hz,
            # Not part of the session contract: a Ray session's handle does not know it.
            "stream_rate_hz": session.rate_hz / session.stream_every if hasattr(session, "stream_every") else None,
        }
    finally:
        _stop(served)


def as_json(result: dict[str, Any]) -> str:
    return json.dumps(result, indent=2, default=lambda o: asdict(o) if hasattr(o, "__dataclass_fields__") else str(o))


if __name__ == "__main__":  # the client process of the benchmarks
    import sys

    options = json.loads(sys.argv[1])
    print(json.dumps(asyncio.run(_clients(options["base_url"], options["tokens"], options["seconds"],
                                          options["mode"], options["probes"]))))
