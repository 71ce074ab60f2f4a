"""A Ray cluster of several nodes on this machine, and what the live-session benchmarks measure on
it (``teleop-study bench-sessions --ray local2``, ``bench-pilot --ray local2``).

* :func:`local_cluster`: a head and ``nodes - 1`` further nodes (:class:`ray.cluster_utils.Cluster`),
  each with its CPUs, ``session_slots`` and a 100 MB object store, all on 127.0.0.1, no dashboard;
  stopped on leaving. ``localN`` (:func:`local_nodes`) is the address that asks for one.
* :func:`admitted_sessions`: how many live-session actors the cluster admits before a new one is
  refused with :class:`~server.live.manager.SessionLimitError` (its capacity).
* :class:`HopSampler`: while the sessions run, the round trip of a no-op input call to each
  session actor (the input's hop from the web server to the actor and back) and, per node, the
  one-way time of a call to a clock actor there (the same machine: one monotonic clock).

The benchmarks (:mod:`server.bench.cluster`) import this module only when ``--ray`` is given.
"""

from __future__ import annotations

import contextlib
import os
import re
import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any

import ray
import ray.exceptions

from server.cluster.sessions import NAMESPACE, SESSION_CPUS, SLOT_RESOURCE, RaySession, _boot_id
from server.kernel.errors import ConfigError
from server.live.manager import SessionLimitError
from server.live.measure import percentiles

#: ``localN``: a cluster of N nodes on this machine, started for the command and stopped after.
LOCAL_ADDRESS = re.compile(r"local(\d+)")
#: The environment variable that keeps every node on loopback when set to 0 (read by Ray's
#: processes when they import Ray; this process's copy is set by :func:`local_cluster`).
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
#: Each node's object store, in [bytes] (the sessions move small messages only).
OBJECT_STORE_BYTES = 100 * 1024**2
#: The Ray system setting (read by each node's raylet from its environment) that sets the nice
#: value of the node's worker processes, the session actors among them; Ray's default is 15, which
#: makes a 100 Hz control loop yield to every other process of a busy machine.
NICENESS_ENV = "RAY_worker_niceness"
#: The owner name of the benchmark's no-op input calls (never a web server's).
PROBE_OWNER = "bench-hop-probe"


def local_nodes(address: str) -> int | None:
    """The node count N of a ``localN`` address, or None for any other address (``local``, the
    executor's one-process cluster, ``auto``, ``HOST:PORT``).

    Raises:
        ConfigError: ``localN`` with N < 1.
    """
    match = LOCAL_ADDRESS.fullmatch(address.strip())
    if match is None:
        return None
    nodes = int(match.group(1))
    if nodes < 1:
        raise ConfigError(f"a local cluster needs at least one node: local1, local2, ...; got {address!r}")
    return nodes


@contextlib.contextmanager
def local_cluster(
    nodes: int, slots_per_node: int, *, cpus_per_node: int = 1, worker_niceness: int | None = 0,
) -> Iterator[str]:
    """Start a cluster of ``nodes`` nodes on 127.0.0.1 and yield its address (``HOST:PORT`` of the
    head's GCS); on leaving, disconnect this process if it joined, and stop every node.

    Args:
        nodes: Node count, the head included.
        slots_per_node: The ``session_slots`` each node declares (sessions it holds at 100 Hz).
        cpus_per_node: The CPUs each node declares.
        worker_niceness: The nice value of the nodes' worker processes (:data:`NICENESS_ENV`);
            0, the web server's own, by default; None keeps Ray's (15).
    """
    if nodes < 1 or slots_per_node < 1:
        raise ConfigError(f"a local cluster needs nodes >= 1 and slots_per_node >= 1, got {nodes} and {slots_per_node}")
    # Loopback only: without it Ray's processes replace 127.0.0.1 by this machine's network address,
    # where no node of this cluster listens. The children read the variable; this process read it
    # when it imported Ray, so its copy is set too.
    os.environ[LOOPBACK_ENV] = "0"
    niceness_before = os.environ.get(NICENESS_ENV)
    if worker_niceness is not None:
        os.environ[NICENESS_ENV] = str(int(worker_niceness))  # the raylets started below read it
    from ray._private import ray_constants
    from ray.cluster_utils import Cluster

    ray_constants.ENABLE_RAY_CLUSTER = False
    node = {
        "num_cpus": cpus_per_node, "resources": {SLOT_RESOURCE: slots_per_node},
        "object_store_memory": OBJECT_STORE_BYTES, "node_ip_address": "127.0.0.1",
    }
    cluster = None
    try:
        cluster = Cluster(initialize_head=True, head_node_args={**node, "include_dashboard": False})
        for _ in range(nodes - 1):
            cluster.add_node(**node)
        cluster.wait_for_nodes()
        yield cluster.address
    finally:
        if ray.is_initialized():
            ray.shutdown()
        if cluster is not None:
            cluster.shutdown()
        if niceness_before is None:
            os.environ.pop(NICENESS_ENV, None)
        else:
            os.environ[NICENESS_ENV] = niceness_before


def cluster_room() -> dict[str, Any]:
    """The nodes of the cluster this process joined, with their CPUs and session slots."""
    alive = [node for node in ray.nodes() if node["Alive"]]
    return {
        "nodes": len(alive),
        "cpus": sum(node["Resources"].get("CPU", 0.0) for node in alive),
        "session_slots": sum(node["Resources"].get(SLOT_RESOURCE, 0.0) for node in alive),
    }


def admitted_sessions(limit: int, *, namespace: str = NAMESPACE + "-capacity") -> dict[str, Any]:
    """Start live-session actors (no scene, no viewer) on the cluster this process joined until one
    is refused or ``limit`` run; stop them all. Returns how many started, on how many nodes each,
    and whether the next was refused."""
    handles: list[RaySession] = []
    refused = False
    try:
        for index in range(limit):
            handle = RaySession(f"capacity-{uuid.uuid4().hex[:8]}-{index}", namespace=namespace, stream=False)
            try:
                handle.start()
            except SessionLimitError:
                refused = True
                break
            handles.append(handle)
    finally:
        by_node: dict[str, int] = {}
        for handle in handles:
            by_node[handle.node_id or "?"] = by_node.get(handle.node_id or "?", 0) + 1
        for handle in handles:
            handle.stop()
    return {"admitted": len(handles), "refused_next": refused, "per_node": sorted(by_node.values(), reverse=True),
            "cpus_per_session": SESSION_CPUS}


@ray.remote(num_cpus=0)
class _Clock:
    """Answers with this process's ``time.monotonic()``: one clock with the caller's on one machine."""

    def now(self) -> float:
        return time.monotonic()


class HopSampler:
    """Samples, on a thread of its own, the Ray hop of the live sessions of ``namespace``.

    * ``input_round_trip``: an input call that the actor drops at once (an input numbered -1 from
      an owner of its own, :meth:`SessionActor.submit`), sent as the web server sends input and
      waited for; it queues in the actor's input lane behind the participants' input.
    * ``one_way_by_node``: the time from sending a call to a clock actor on each node to its
      arrival there (valid on one machine only, which the local cluster is).

    ``interval_s`` apart, taking the sessions' actors in turn; session actors are looked up by name
    every second, so those the benchmark creates later are sampled too.
    """

    def __init__(self, namespace: str = NAMESPACE, *, interval_s: float = 0.025, one_way: bool = True) -> None:
        self.namespace = namespace
        self.interval_s = float(interval_s)
        self.round_trip_s: list[float] = []
        self.one_way_s: dict[str, list[float]] = {}
        self.session_nodes: dict[str, str] = {}
        self._clocks: dict[str, Any] = {}
        if one_way:
            from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

            for node in ray.nodes():
                if node["Alive"]:
                    strategy = NodeAffinitySchedulingStrategy(node["NodeID"], soft=False)
                    self._clocks[node["NodeID"]] = _Clock.options(scheduling_strategy=strategy).remote()
            ray.get([clock.now.remote() for clock in self._clocks.values()], timeout=60)
        self._actors: dict[str, Any] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hop-sampler", daemon=True)
        self._boot_id = _boot_id()

    def start(self) -> HopSampler:
        self._thread.start()
        return self

    def _refresh(self) -> None:
        for entry in ray.util.list_named_actors(all_namespaces=True):
            name = entry["name"]
            if entry["namespace"] != self.namespace or name in self._actors:
                continue
            try:
                actor = ray.get_actor(name, namespace=self.namespace)
                self.session_nodes[name] = ray.get(actor.ready.remote(), timeout=10)["node_id"]
            except (ValueError, ray.exceptions.RayError):
                continue  # gone meanwhile, or still starting: next time
            self._actors[name] = actor

    def _run(self) -> None:
        refreshed = 0.0
        turn = 0
        while not self._stop.wait(self.interval_s):
            if time.monotonic() - refreshed > 1.0:
                self._refresh()
                refreshed = time.monotonic()
            targets = [("session", name) for name in self._actors] + [("clock", node) for node in self._clocks]
            if not targets:
                continue
            kind, key = targets[turn % len(targets)]
            turn += 1
            try:
                if kind == "session":
                    sent = time.monotonic()
                    ray.get(self._actors[key].submit.remote(PROBE_OWNER, -1, ((0.0, 0.0), 0.0, False, False, False),
                                                            sent, sent, self._boot_id), timeout=5)
                    self.round_trip_s.append(time.monotonic() - sent)
                else:
                    sent = time.monotonic()
                    arrived = ray.get(self._clocks[key].now.remote(), timeout=5)
                    self.one_way_s.setdefault(key, []).append(arrived - sent)
            except ray.exceptions.RayError:
                self._actors.pop(key, None)  # a session stopped: it is looked up again if it returns

    def stop(self) -> dict[str, Any]:
        """Stop sampling; the figures (percentiles in [ms])."""
        self._stop.set()
        self._thread.join(10)
        for clock in self._clocks.values():
            with contextlib.suppress(ray.exceptions.RayError, ValueError):
                ray.kill(clock)
        nodes = sorted(set(self.session_nodes.values()) | set(self._clocks))
        return {
            "input_round_trip": percentiles(self.round_trip_s),
            "one_way_by_node": [percentiles(self.one_way_s.get(node, [])) for node in nodes if node in self._clocks],
            "sessions_per_node": sorted((list(self.session_nodes.values()).count(node) for node in nodes), reverse=True),
        }


__all__ = ["HopSampler", "LOCAL_ADDRESS", "admitted_sessions", "cluster_room", "local_cluster", "local_nodes"]
