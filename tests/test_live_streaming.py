"""Streaming a scene through viser: instanced batches, loopback binding, poses-only frames."""

from __future__ import annotations

import asyncio
import socket

import mujoco
import numpy as np
import pytest

from server.live.frames import decode_frame, pose_updates
from server.live.geometry import quaternion_multiply, scene_batches
from server.live.streaming import SceneStreamer, _MovingInstances
from server.sim.scene import Scene
from server.sim.tasks import task_names


@pytest.fixture(scope="module")
def scene() -> Scene:
    scene = Scene("pick_place")
    scene.reset(0)
    for _ in range(20):
        mujoco.mj_step(scene.model, scene.data)
    return scene


@pytest.mark.parametrize("task", task_names())
def test_every_visible_geom_of_every_task_is_drawn_once(task):
    model = Scene(task).model
    batches = scene_batches(model)
    drawn = np.concatenate([b.geom_ids for b in batches])
    visible = [
        g for g in range(model.ngeom) if model.geom_group[g] <= 2 and model.geom_rgba[g][3] > 0
    ]
    capsules = [g for g in visible if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
    assert sorted(set(drawn.tolist())) == visible
    # A capsule is a cylinder and two end spheres; everything else is one instance.
    assert len(drawn) == len(visible) + 2 * len(capsules)
    for batch in batches:
        welded = model.body_weldid[model.geom_bodyid[batch.geom_ids]] == 0
        assert (not batch.dynamic) == bool(welded.all()) and (welded.all() or not welded.any())
    assert len(batches) <= 6  # {box, sphere, cylinder} x {static, moving}


def test_instance_poses_match_mujoco(scene):
    data = scene.data
    for batch in scene_batches(scene.model):
        quats = batch.wxyzs(data)
        positions = batch.positions(data)
        for i, geom in enumerate(batch.geom_ids):
            expected = np.zeros(4)
            mujoco.mju_mat2Quat(expected, data.geom_xmat[geom])
            assert min(np.abs(quats[i] - expected).max(), np.abs(quats[i] + expected).max()) < 1e-9
            z_axis = data.geom_xmat[geom].reshape(3, 3)[:, 2]
            np.testing.assert_allclose(positions[i], data.geom_xpos[geom] + batch.offsets[i] * z_axis, atol=1e-12)


@pytest.mark.parametrize("task", task_names())
def test_a_frame_s_poses_are_each_batch_s_poses_in_float32(task):
    """The streamer's one-pass poses (flat takes, one matmul) are the batches' own, every task."""
    scene = Scene(task)
    scene.reset(2)
    for _ in range(30):
        mujoco.mj_step(scene.model, scene.data)
    batches = [b for b in scene_batches(scene.model) if b.dynamic]
    moving = _MovingInstances(batches)
    positions, wxyzs = moving.poses(scene.data)
    assert positions.dtype == wxyzs.dtype == np.float32
    for batch, rows in zip(batches, moving.slices):
        np.testing.assert_array_equal(positions[rows], batch.positions(scene.data).astype(np.float32))
        np.testing.assert_allclose(wxyzs[rows], batch.wxyzs(scene.data).astype(np.float32), atol=1e-6)


def test_only_the_batches_that_moved_are_changed(scene):
    batches = [b for b in scene_batches(scene.model) if b.dynamic]
    moving = _MovingInstances(batches)
    assert len(batches) >= 2
    first = moving.poses(scene.data)
    assert moving.changed(*first, None) == list(range(len(batches)))  # nothing sent yet: all
    assert moving.changed(*moving.poses(scene.data), first) == []  # nothing moved
    positions, wxyzs = (a.copy() for a in first)
    last = moving.slices[-1]
    wxyzs[last.stop - 1, 0] += 0.5  # the last instance of the last batch turns
    assert moving.changed(positions, wxyzs, first) == [len(batches) - 1]
    positions[moving.slices[0].start, 2] += 0.01  # and the first of the first moves
    assert moving.changed(positions, wxyzs, first) == [0, len(batches) - 1]


def test_capsule_caps_sit_at_the_ends_of_the_segment(scene):
    model, data = scene.model, scene.data
    spheres = next(b for b in scene_batches(model) if b.kind == "sphere" and b.dynamic)
    capsule = next(
        g for g in spheres.geom_ids.tolist() if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    )
    rows = np.nonzero(spheres.geom_ids == capsule)[0]
    radius, half_length = model.geom_size[capsule][:2]
    assert sorted(spheres.offsets[rows]) == pytest.approx([-half_length, half_length])
    np.testing.assert_allclose(spheres.scales[rows], radius)


def test_quaternion_products_match_mujoco():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 100, 4))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    expected = np.zeros((100, 4))
    for i in range(100):
        mujoco.mju_mulQuat(expected[i], a[i], b[i])
    np.testing.assert_allclose(quaternion_multiply(a, b), expected, atol=1e-12)


@pytest.fixture
def streamer(scene):
    streamer = SceneStreamer(scene.model, scene.data)
    streamer.start()
    yield streamer
    streamer.stop()


def test_the_viewer_listens_on_loopback_on_the_port_it_reports(streamer):
    assert streamer.host == "127.0.0.1"
    with socket.create_connection(("127.0.0.1", streamer.port), timeout=2):
        pass
    # The port is the bound one (viser moves to another port when its first choice is taken).
    assert streamer._server.get_port() == streamer.port


def test_frames_after_the_geometry_carry_only_moving_poses(scene, streamer):
    """A connected client gets the meshes once; after that, each frame has only pose arrays."""
    import websockets.asyncio.client
    import viser

    async def watch() -> tuple[list[dict], list[dict]]:
        uri = f"ws://127.0.0.1:{streamer.port}"
        async with websockets.asyncio.client.connect(
            uri, subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        ) as client:
            initial = []
            # The backlog (geometry, camera, theme) arrives first.
            while not any(m.get("type") == "ReplayDoneMessage" for m in initial):
                initial += decode_frame(await asyncio.wait_for(client.recv(), 5))
            later = []
            for _ in range(5):
                for _ in range(3):
                    mujoco.mj_step(scene.model, scene.data)
                scene.data.qpos[scene.handles.arm_qpos_adr[0]] += 0.01  # move the arm
                mujoco.mj_kinematics(scene.model, scene.data)
                streamer.push()
                later += decode_frame(await asyncio.wait_for(client.recv(), 5))
            return initial, later

    initial, later = asyncio.run(watch())
    created = {m["name"] for m in initial if m.get("type") == "BatchedMeshesMessage"}
    assert created == {b.name for b in streamer.batches}
    assert {m["type"] for m in later} == {"SceneNodeUpdateMessage"}
    updates = pose_updates(later)
    assert set(updates) <= {b.name for b in streamer.dynamic}
    assert "/dynamic/cylinder" in updates  # the arm's links
    for name, props in updates.items():
        assert set(props) <= {"batched_positions", "batched_wxyzs"}
        n = len(next(b for b in streamer.batches if b.name == name))
        assert props["batched_positions"].size == 3 * n


def _replay(port: int, frames_after: int = 0, between=None) -> tuple[list[dict], list[dict]]:
    """What a viewer connecting now receives: its backlog up to viser's end-of-replay marker,
    then ``frames_after`` frames, each after calling ``between``."""
    import websockets.asyncio.client
    import viser

    async def watch() -> tuple[list[dict], list[dict]]:
        async with websockets.asyncio.client.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        ) as client:
            initial: list[dict] = []
            while not any(m.get("type") == "ReplayDoneMessage" for m in initial):
                initial += decode_frame(await asyncio.wait_for(client.recv(), 5))
            later: list[dict] = []
            for _ in range(frames_after):
                between()
                later.append(decode_frame(await asyncio.wait_for(client.recv(), 5)))
            return initial, later

    return asyncio.run(watch())


def _move_arm(scene: Scene, step: float = 0.01) -> None:
    scene.data.qpos[scene.handles.arm_qpos_adr[0]] += step
    mujoco.mj_kinematics(scene.model, scene.data)


def test_a_frame_updates_each_moving_batch_in_one_message(scene, streamer):
    """Positions and orientations of a batch travel together: one update message per batch."""

    def move_and_push() -> None:
        _move_arm(scene)
        streamer.push()

    _, frames = _replay(streamer.port, frames_after=3, between=move_and_push)
    for messages in frames:
        names = [m["name"] for m in messages if m.get("type") == "SceneNodeUpdateMessage"]
        assert "/dynamic/cylinder" in names
        assert len(names) == len(set(names))  # not one message per property
        for message in messages:
            assert set(message["updates"]) == {"batched_positions", "batched_wxyzs"}


def test_a_frame_goes_out_without_a_flush_from_the_simulation_thread(scene, streamer, monkeypatch):
    """viser's outgoing window is off for the scene, so a frame needs no flush event (one wakeup of
    viser's event loop fewer per frame) and still reaches the viewer."""
    flushes = []
    monkeypatch.setattr(streamer._server, "flush", lambda: flushes.append(1))

    def move_and_push() -> None:
        _move_arm(scene)
        streamer.push()

    _, frames = _replay(streamer.port, frames_after=2, between=move_and_push)
    assert all("/dynamic/cylinder" in pose_updates(messages) for messages in frames)
    assert flushes == []


def test_a_viewer_that_connects_later_sees_the_latest_poses(scene, streamer):
    for _ in range(4):
        _move_arm(scene)
        streamer.push()
    initial, _ = _replay(streamer.port)
    latest = pose_updates(initial)
    for index, (handle, batch) in enumerate(zip(streamer._dynamic_handles, streamer.dynamic)):
        rows = streamer._moving.slices[index]
        sent_positions, sent_wxyzs = (array[rows] for array in streamer._last_frame)
        np.testing.assert_array_equal(handle.batched_positions, sent_positions)  # what the handle reads back
        if batch.name in latest:
            np.testing.assert_array_equal(latest[batch.name]["batched_positions"].reshape(-1, 3), sent_positions)
            np.testing.assert_array_equal(latest[batch.name]["batched_wxyzs"].reshape(-1, 4), sent_wxyzs)
    assert "/dynamic/cylinder" in latest


def test_rebinding_shows_another_scene_on_the_same_server(streamer):
    port = streamer.port
    other = Scene("table_cleaning")
    other.reset(1)
    streamer.rebind(other.model, other.data)
    assert streamer.port == port and streamer.running
    assert {b.name for b in streamer.batches} >= {"/dynamic/box", "/static/box"}
    assert streamer.push() >= 0.0


def _viser_bytes(message) -> bytes:
    import msgspec

    return msgspec.msgpack.encode(message.as_serializable_dict())


def test_the_viewer_relay_passes_camera_reports_only():
    """A browser's ShareUrlRequest (viser would open a public tunnel to the viewer), GUI input and
    junk never reach the session's viser server; the camera report does."""
    import queue
    import threading

    import viser
    import websockets.asyncio.server
    from starlette.applications import Starlette
    from starlette.routing import WebSocketRoute
    from starlette.testclient import TestClient
    from viser import _messages

    from server.live.proxy import relay_viewer

    received: list[str] = []
    ports: queue.Queue = queue.Queue()
    loop = asyncio.new_event_loop()
    stop = loop.create_future()

    async def record(connection) -> None:
        async for frame in connection:
            received.append(frame)

    async def upstream() -> None:
        async with websockets.asyncio.server.serve(record, "127.0.0.1", 0) as server:
            ports.put(server.sockets[0].getsockname()[1])
            await stop

    thread = threading.Thread(target=loop.run_until_complete, args=(upstream(),), daemon=True)
    thread.start()
    port = ports.get(timeout=5)

    async def endpoint(websocket) -> None:
        await relay_viewer(websocket, port)

    camera = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(1.0, 0.0, 0.5), fov=1.0, near=0.01, far=100.0,
        image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0),
    )
    try:
        client = TestClient(Starlette(routes=[WebSocketRoute("/viewer", endpoint)]))
        with client.websocket_connect("/viewer", subprotocols=[f"viser-v{viser.__version__}"]) as ws:
            ws.send_bytes(_viser_bytes(_messages.ShareUrlRequest()))
            ws.send_bytes(_viser_bytes(_messages.ShareUrlDisconnect()))
            ws.send_bytes(b"\xc1 not msgpack")
            ws.send_bytes(_viser_bytes(camera))
            for _ in range(200):
                if received:
                    break
                threading.Event().wait(0.01)
    finally:
        loop.call_soon_threadsafe(stop.set_result, None)
        thread.join(timeout=5)
    import msgspec

    assert [msgspec.msgpack.decode(frame)["type"] for frame in received] == ["ViewerCameraMessage"]


def test_a_session_viewer_refuses_to_open_a_share_url(streamer):
    assert streamer._server.request_share_url() is None
    assert streamer._server._share_tunnel is None


def test_the_relay_reads_a_browser_message_type_and_nothing_else():
    import msgspec
    from viser import _messages

    from server.live.proxy import client_message_type

    camera = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(1.0, 0.0, 0.5), fov=1.0, near=0.01, far=100.0,
        image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0),
    )
    assert client_message_type(_viser_bytes(camera)) == "ViewerCameraMessage"
    assert client_message_type(_viser_bytes(_messages.ShareUrlRequest())) == "ShareUrlRequest"
    for junk in (b"\xc1 not msgpack", b"", msgspec.msgpack.encode([1, 2]), msgspec.msgpack.encode({"type": 3}),
                 msgspec.msgpack.encode({"kind": "ViewerCameraMessage"}), msgspec.msgpack.encode("ViewerCameraMessage")):
        assert client_message_type(junk) is None


def _loop_policy(streamer: SceneStreamer) -> tuple[int, int]:
    """The scheduling policy (without the reset-on-fork flag) and the real-time priority of the
    streamer's viser event-loop thread."""
    import concurrent.futures
    import os

    loop = streamer._server._websock_server._background_event_loop
    answer: concurrent.futures.Future = concurrent.futures.Future()
    reset_on_fork = getattr(os, "SCHED_RESET_ON_FORK", 0)
    loop.call_soon_threadsafe(lambda: answer.set_result(
        (os.sched_getscheduler(0) & ~reset_on_fork, os.sched_getparam(0).sched_priority)))
    return answer.result(timeout=5)


def _skip_without_realtime() -> None:
    from server.live.ticker import realtime_permitted

    why_not = realtime_permitted(10)
    if why_not is not None:
        pytest.skip(why_not)


def test_the_viewer_loop_runs_real_time_when_asked(scene):
    import os

    _skip_without_realtime()
    for priority, expected in ((10, (os.SCHED_FIFO, 10)), (0, (os.SCHED_OTHER, 0))):
        streamer = SceneStreamer(scene.model, scene.data, realtime_priority=priority)
        streamer.start()
        try:
            assert _loop_policy(streamer) == expected
            assert streamer.realtime_error is None
        finally:
            streamer.stop()


def test_a_session_s_viewer_loop_runs_one_real_time_priority_below_its_ticker():
    import os

    from server.live.session import LiveSession
    from server.live.trial import TrialSpec

    _skip_without_realtime()
    session = LiveSession("rt-viewer", stream=True, realtime_priority=10)
    session.load(TrialSpec(key="t1", task="pick_place", map="cartesian_ms", time_limit_s=30.0, seed=3))
    try:
        assert _loop_policy(session.streamer) == (os.SCHED_FIFO, 9)
    finally:
        session.stop()
