"""Stream one scene to browsers through its own viser server on the loopback interface.

The geometry goes out once, as instanced batches (see :mod:`server.live.geometry`); every frame
afterwards sends only the moving batches' position and orientation arrays, one message per batch,
and leaves at once: viser's 1/60 s outgoing window is off for the scene (see
:func:`_send_without_window`).

The viser server binds 127.0.0.1 on a free port that the operating system picks (port 0); the
bound port is read back from the server. Participants never reach it directly: the web server
proxies its websocket (see :mod:`server.live.proxy`).
"""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from server.live.geometry import UNIT_MESHES, GeomBatch, scene_batches


_RICH_LOCK = threading.Lock()


@contextlib.contextmanager
def quiet_viser():
    """Silence the banner and "Server stopped" lines that viser prints through rich's global
    console (whatever ``verbose`` says), without touching ``sys.stdout``: redirecting it from
    several session threads at once would leave it pointing at a discarded buffer."""
    import rich

    with _RICH_LOCK:
        rich.reconfigure(file=io.StringIO())
        try:
            yield
        finally:
            rich.reconfigure()


def configure_lean_rendering(server) -> None:
    """What the browser draws per frame, kept cheap for a weak (or software) GPU: no shadows (the
    default lights' three shadow cascades are three more passes over the scene every frame) and no
    environment map (image-based lighting samples it for every pixel): the two default lights
    light the scene. Together they halve a software-rendered frame's time at full resolution."""
    server.scene.configure_default_lights(enabled=True, cast_shadow=False)
    server.scene.configure_environment_map(None)


def _set_instance_poses(handle, positions: np.ndarray, wxyzs: np.ndarray) -> None:
    """``handle.batched_positions = positions; handle.batched_wxyzs = wxyzs`` as one viser update
    message instead of two.

    Assigning a viser handle's property casts the value against the property's type hint and
    compares it with the stored array before it queues an update: about 0.05 ms per property,
    two thirds of a frame's cost on the simulation thread, for values this streamer has already
    cast (float32) and compared (only changed batches come here). This stores both arrays on the
    handle (so reading them back gives the frame just sent) and queues the update viser would
    queue for them, as one message carrying both properties, which viser coalesces with the next
    frame's as it does the single-property ones. ``positions`` and ``wxyzs`` are fresh arrays of
    one frame that nothing mutates afterwards, so the message may hold them without copying.
    """
    from viser._messages import SceneNodeUpdateMessage

    impl = handle._impl
    if impl.removed:
        raise RuntimeError(f"cannot update the removed batch {impl.name!r}")
    impl.props.batched_positions = positions
    impl.props.batched_wxyzs = wxyzs
    impl.api._queue_scene_message(
        SceneNodeUpdateMessage(impl.name, {"batched_positions": positions, "batched_wxyzs": wxyzs})
    )


def _send_without_window(server) -> bool:
    """Have viser send the scene's messages as soon as they are queued rather than gathering
    them into windows of 1/60 s; True if this viser allows it (else every frame must flush).

    A frame's messages are queued together inside ``server.atomic()``, which viser releases as one
    window when the block ends, so a window adds nothing here. Gathering one costs viser's event
    loop a flush event from the simulation thread per frame and a 1/60 s timer after every frame
    sent: about a fifth of its work at 33 frames/s.
    """
    buffer = getattr(getattr(server, "_websock_server", None), "_broadcast_buffer", None)
    if buffer is None or not isinstance(getattr(buffer, "window_duration_sec", None), float):
        return False
    buffer.window_duration_sec = 0.0
    return True


def _no_share_url(verbose: bool = True) -> None:
    """Stands in for ``ViserServer.request_share_url``: a session's viewer is never shared."""
    return None


@dataclass
class StreamStats:
    """Wall time spent pushing frames, in [s] (the cost on the simulation thread)."""

    frames: int = 0
    total_s: float = 0.0
    last_s: float = 0.0
    samples: list[float] = field(default_factory=list)
    keep_samples: bool = False

    def add(self, seconds: float) -> None:
        self.frames += 1
        self.total_s += seconds
        self.last_s = seconds
        if self.keep_samples:
            self.samples.append(seconds)

    @property
    def mean_ms(self) -> float:
        return 1000.0 * self.total_s / self.frames if self.frames else 0.0


def _right_product_matrices(quaternions: np.ndarray) -> np.ndarray:
    """(N, 4, 4) matrices ``M`` with ``M[n] @ a == a ⊗ quaternions[n]`` (w, x, y, z) for any ``a``."""
    w, x, y, z = quaternions.T
    return np.stack([
        np.stack([w, -x, -y, -z], axis=1),
        np.stack([x, w, z, -y], axis=1),
        np.stack([y, -z, w, x], axis=1),
        np.stack([z, y, -x, w], axis=1),
    ], axis=1)


class _MovingInstances:
    """Every moving instance of a scene in one set of arrays, and each batch's slice of them.

    :meth:`poses` computes a frame's instance poses from MuJoCo's state in a handful of numpy
    calls (the same values as :meth:`GeomBatch.positions` and :meth:`GeomBatch.wxyzs`, in
    float32): the positions and the offsets' axes are taken from the flat ``geom_xpos`` and
    ``geom_xmat`` with precomputed indices, and each orientation is its body's quaternion times a
    fixed 4x4 matrix (the right product with the geom's local orientation) in one ``matmul``.
    That took a pose frame of pick and place (25 moving instances, three batches) from 66 to
    33 µs before any message is queued. :meth:`changed` tells which batches differ from the
    last frame sent, with one comparison over all instances.
    """

    def __init__(self, batches: list[GeomBatch]) -> None:
        geom_ids = np.concatenate([b.geom_ids for b in batches]) if batches else np.zeros(0, int)
        offsets = np.concatenate([b.offsets for b in batches]) if batches else np.zeros(0)
        local_wxyzs = np.concatenate([b.local_wxyzs for b in batches]) if batches else np.zeros((0, 4))
        self.body_ids = np.concatenate([b.body_ids for b in batches]) if batches else np.zeros(0, int)
        self.any_offset = bool(offsets.any())
        bounds = np.cumsum([0] + [len(b) for b in batches])
        self.slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        self._starts = bounds[:-1].astype(np.intp)
        ids = geom_ids.astype(np.intp)[:, None]
        self._xpos_index = ids * 3 + np.arange(3)  # (N, 3) into geom_xpos.ravel()
        self._z_axis_index = ids * 9 + np.array([2, 5, 8])  # the local z axis: column 2 of geom_xmat
        self._offsets = offsets[:, None]
        self._right = _right_product_matrices(local_wxyzs)

    def poses(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """(positions (N, 3), wxyzs (N, 4)) of every moving instance, float32, fresh arrays."""
        positions = data.geom_xpos.ravel().take(self._xpos_index)
        if self.any_offset:
            positions += self._offsets * data.geom_xmat.ravel().take(self._z_axis_index)
        wxyzs = np.matmul(self._right, data.xquat.take(self.body_ids, axis=0)[:, :, None])[:, :, 0]
        return positions.astype(np.float32), wxyzs.astype(np.float32)

    def changed(self, positions: np.ndarray, wxyzs: np.ndarray, last: tuple[np.ndarray, np.ndarray] | None) -> list[int]:
        """The batches whose instances differ from ``last`` (every batch when there is none)."""
        if last is None:
            return list(range(len(self.slices)))
        moved = (positions != last[0]).any(axis=1)
        moved |= (wxyzs != last[1]).any(axis=1)
        if not len(moved):
            return []
        return np.flatnonzero(np.logical_or.reduceat(moved, self._starts)).tolist()


class SceneStreamer:
    """One viser server showing one MuJoCo scene.

    Args:
        model: The compiled scene.
        data: Its state, read at :meth:`start` (static geometry) and at every :meth:`push`.
        camera: Initial viewpoint as (position, look_at) in [m]; defaults to
            :func:`behind_base_camera`.
        host: Interface to bind; loopback by default and by design.
        realtime_priority: ``SCHED_FIFO`` priority for viser's event-loop thread, which sends the
            frames (0: the normal policy), as the session's ticker gets (:mod:`server.live.ticker`):
            a viewer's frames then leave as they are made, not when the normal threads let them.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        *,
        camera: tuple[np.ndarray, np.ndarray] | None = None,
        host: str = "127.0.0.1",
        realtime_priority: int = 0,
    ) -> None:
        self.model = model
        self.data = data
        self.host = host
        self.batches: list[GeomBatch] = scene_batches(model)
        self.dynamic = [b for b in self.batches if b.dynamic]
        self.camera = camera or behind_base_camera(model)
        self.stats = StreamStats()
        self._server = None
        self._handles: list = []
        self._dynamic_handles: list = []
        self._moving = _MovingInstances([])
        #: The last frame sent: (positions, wxyzs) of every moving instance, or None.
        self._last_frame: tuple[np.ndarray, np.ndarray] | None = None
        self._unwindowed = False
        self.port: int | None = None
        self.realtime_priority = int(realtime_priority)
        #: Why viser's event loop does not run under ``SCHED_FIFO`` when asked to (None: it does,
        #: or it was not asked); set from that loop's thread shortly after :meth:`start`.
        self.realtime_error: str | None = None

    # ---------------------------------------------------------------------------------------------

    def start(self) -> int:
        """Start the viser server, send the geometry, and return the bound port."""
        import viser  # imported here: importing viser starts nothing, but it is heavy

        with quiet_viser():
            server = viser.ViserServer(host=self.host, port=0, verbose=False)
        logging.getLogger("websockets").setLevel(logging.WARNING)
        # viser answers a client's ShareUrlRequest by opening a public tunnel to this server; its
        # handler looks the method up on the instance, so this one refuses (the relay also drops
        # the message, see server/live/proxy.py).
        server.request_share_url = _no_share_url
        self._server = server
        self._unwindowed = _send_without_window(server)
        if self.realtime_priority > 0:
            self._enter_realtime(server)
        self.port = int(server.get_port())
        server.gui.configure_theme(show_logo=False, show_share_button=False, dark_mode=False)
        server.gui.main_panel.minimize()
        configure_lean_rendering(server)
        self._set_camera()
        self._add_geometry()
        return self.port

    def _enter_realtime(self, server) -> None:
        from server.live.ticker import enter_realtime

        loop = getattr(getattr(server, "_websock_server", None), "_background_event_loop", None)
        if loop is None:
            self.realtime_error = "viser's event loop was not found"
            return

        def enter() -> None:
            self.realtime_error = enter_realtime(self.realtime_priority)

        loop.call_soon_threadsafe(enter)

    def _set_camera(self) -> None:
        position, look_at = self.camera
        camera = self._server.initial_camera
        camera.position = tuple(float(v) for v in position)
        camera.look_at = tuple(float(v) for v in look_at)
        camera.up = (0.0, 0.0, 1.0)

    def rebind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Show another scene on the same server (connected viewers stay connected)."""
        self._remove_geometry()
        self.model, self.data = model, data
        self.batches = scene_batches(model)
        self.dynamic = [b for b in self.batches if b.dynamic]
        self.camera = behind_base_camera(model)
        if self._server is not None:
            self._set_camera()
            self._add_geometry()

    def clear(self) -> None:
        """Remove every geom from the view."""
        self._remove_geometry()
        self.batches, self.dynamic = [], []

    def _add_geometry(self) -> None:
        server = self._server
        meshes = {kind: factory() for kind, factory in UNIT_MESHES.items()}
        mujoco.mj_kinematics(self.model, self.data)
        with server.atomic():
            for batch in self.batches:
                mesh = meshes[batch.kind]
                handle = server.scene.add_batched_meshes_simple(
                    batch.name,
                    vertices=mesh.vertices,
                    faces=mesh.faces,
                    batched_wxyzs=batch.wxyzs(self.data).astype(np.float32),
                    batched_positions=batch.positions(self.data).astype(np.float32),
                    batched_scales=batch.scales,
                    batched_colors=batch.colors,
                    batched_opacities=batch.opacities if (batch.opacities < 1.0).any() else None,
                    flat_shading=mesh.flat_shading,
                    lod="off",
                    cast_shadow=False,
                    receive_shadow=False,
                )
                self._handles.append(handle)
        self._dynamic_handles = [h for h, b in zip(self._handles, self.batches) if b.dynamic]
        self._moving = _MovingInstances(self.dynamic)
        self._last_frame = None
        server.flush()

    def _remove_geometry(self) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles, self._dynamic_handles = [], []
        self._moving = _MovingInstances([])
        self._last_frame = None

    def push(self) -> float:
        """Send the moving batches' current poses; returns the wall time it took in [s].

        The poses of every moving instance are computed in one vectorised pass; a batch whose poses
        did not change since the last frame (objects at rest, an arm standing still) sends nothing.
        """
        if self._server is None:
            return 0.0
        started = time.perf_counter()
        moving = self._moving
        positions, wxyzs = moving.poses(self.data)
        changed = moving.changed(positions, wxyzs, self._last_frame)
        if changed:
            with self._server.atomic():
                for index in changed:
                    rows = moving.slices[index]
                    _set_instance_poses(self._dynamic_handles[index], positions[rows], wxyzs[rows])
            if not self._unwindowed:
                self._server.flush()  # viser sends what is queued now, not at its next 1/60 s window
            self._last_frame = (positions, wxyzs)
        elapsed = time.perf_counter() - started
        self.stats.add(elapsed)
        return elapsed

    def client_count(self) -> int:
        return 0 if self._server is None else len(self._server.get_clients())

    def stop(self) -> None:
        """Stop the viser server (idempotent)."""
        server, self._server = self._server, None
        if server is not None:
            with quiet_viser():
                server.stop()

    @property
    def running(self) -> bool:
        return self._server is not None


#: Where the live view looks: the middle of the robot's workspace on the table, in [m].
WORKSPACE_CENTRE = np.array([0.45, 0.0, 0.0])
#: The live view's camera relative to the robot's base, in [m]: behind it (-x) and above, on the
#: base's x-z plane, so that it looks along +x. The controls are drawn for this view: stick right
#: moves the gripper to the robot's right (-y), which is screen-right; forward moves it away (+x).
CAMERA_FROM_BASE = np.array([-0.45, 0.0, 1.75])


def behind_base_camera(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(position, look_at) in [m]: the participant's view from behind and above the robot's base
    (the body ``robot_base``; the world origin when a model has none), looking along +x at
    :data:`WORKSPACE_CENTRE` offset by the base's y."""
    try:
        base = np.array(model.body("robot_base").pos, dtype=float)
    except KeyError:
        base = np.zeros(3)
    look_at = WORKSPACE_CENTRE + np.array([base[0], base[1], 0.0])
    position = np.array([base[0], base[1], 0.0]) + CAMERA_FROM_BASE
    return position, look_at
