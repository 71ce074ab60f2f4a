"""Live sessions on a Ray cluster against one process per session, in one run:
``teleop-study bench-sessions --ray ADDRESS`` and ``teleop-study bench-pilot --ray ADDRESS``.

Each run measures the *process* isolation first (one process per session on this machine, the
default of ``serve``) and then the *ray* isolation (one :class:`~server.cluster.sessions.SessionActor`
per session) with the same session or participant counts, so that one table compares them under
the same load of the machine. ``ADDRESS`` is either a running cluster (``auto``, ``HOST:PORT``),
measured as it is, or ``localN``: a cluster of N nodes on this machine
(:func:`server.cluster.local.local_cluster`), started for the run and stopped after; with
``ray_nodes`` (``--ray-nodes 1 2``) one such cluster of each size in turn, so that the table also
compares one node with two.

Per Ray cluster the run first counts the sessions it *admits* (actors started until the next is
refused: its capacity, which for a cluster should be the sum of its nodes'); a count above that is
reported as not run, and a count whose sessions do not all start (the machine too busy) as
failed; the run goes on. For each count it then reports, as :mod:`server.bench.live` does for the
process isolation, how many sessions hold 100 Hz, their missed ticks and the input → pose latency
at the server (which, for a Ray session, includes the input's hop from the web server to the
actor: on one machine both use one monotonic clock), plus what the Ray path adds on its own:
the round trip of a no-op input call to each session actor while the sessions run, and the
one-way time of a call to each node (:class:`server.cluster.local.HopSampler`).

This module imports nothing of Ray itself (only :mod:`server.cluster` may); it loads
:mod:`server.cluster.local` when a Ray run starts.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.bench.live import concurrency, latency
from server.kernel.errors import ConfigError
from server.live.measure import load_average

#: The session slots of each node of a local cluster: this 2-core machine holds 8 sessions at
#: 100 Hz (``bench-sessions``), and each local node declares one CPU.
DEFAULT_SLOTS_PER_NODE = 4


@dataclass(frozen=True)
class Target:
    """Where one series of the table runs its sessions.

    Attributes:
        isolation: ``process`` or ``ray``.
        nodes: The node count of a local cluster started for the series; None for a running one.
        address: The running cluster's address (``ray`` without ``nodes``).
    """

    isolation: str
    nodes: int | None = None
    address: str | None = None

    @property
    def label(self) -> str:
        if self.isolation == "process":
            return "process"
        return f"ray, {self.nodes} node{'s' if self.nodes != 1 else ''}" if self.nodes else f"ray at {self.address}"


def targets(address: str, ray_nodes: list[int] | None = None) -> list[Target]:
    """The series of one ``--ray ADDRESS`` run: the process isolation, then each Ray cluster.

    Raises:
        ConfigError: ``ray_nodes`` with an address that is not ``localN``, or a node count below 1.
    """
    from server.cluster.local import local_nodes

    nodes = local_nodes(address)
    if nodes is None:
        if ray_nodes:
            raise ConfigError(f"--ray-nodes needs a local cluster (--ray local2), not {address!r}")
        return [Target("process"), Target("ray", address=address.strip())]
    counts = list(ray_nodes) if ray_nodes else [nodes]
    if min(counts) < 1:
        raise ConfigError(f"--ray-nodes must all be at least 1, got {counts}")
    return [Target("process")] + [Target("ray", nodes=n) for n in counts]


@contextlib.contextmanager
def _cluster(target: Target, slots_per_node: int, *, join: bool, worker_niceness: int | None) -> Iterator[str | None]:
    """The cluster of ``target`` (started when local), joined by this process when ``join``; yields
    its address (None for the process isolation)."""
    if target.isolation == "process":
        yield None
        return
    from server.cluster.local import local_cluster
    from server.cluster.sessions import join_cluster

    with contextlib.ExitStack() as stack:
        address = target.address
        if target.nodes is not None:
            address = stack.enter_context(local_cluster(target.nodes, slots_per_node, worker_niceness=worker_niceness))
        if join:
            leave = join_cluster(address)
            if leave is not None:
                stack.callback(leave)
        yield address


def _capacity(counts: list[int]) -> dict[str, Any]:
    """The joined cluster's room and the sessions it admits: actors are started until one is
    refused, at most one more than the larger of the counts and the cluster's session slots."""
    from server.cluster.local import admitted_sessions, cluster_room

    room = cluster_room()
    return {**room, **admitted_sessions(max(max(counts), int(room["session_slots"])) + 1)}


def _sampling(target: Target) -> contextlib.AbstractContextManager:
    if target.isolation == "process":
        return contextlib.nullcontext(None)
    from server.cluster.local import HopSampler

    @contextlib.contextmanager
    def sampled() -> Iterator[dict[str, Any]]:
        sampler = HopSampler(one_way=target.nodes is not None).start()
        figures: dict[str, Any] = {}
        try:
            yield figures
        finally:
            figures.update(sampler.stop())

    return sampled()


def _summary(label: str, run: dict[str, Any], lat: dict[str, Any] | None, hop: dict[str, Any] | None) -> dict[str, Any]:
    """One row of the table."""
    per_session = run.get("per_session", [])
    ticks = sum(s["ticks"] for s in per_session)
    missed = sum(round((s["missed_fraction"] or 0) * s["ticks"]) for s in per_session)
    server = (lat or {}).get("server_input_to_pose_push", {})
    row = {
        "isolation": label,
        "sessions": run["sessions"],
        "holding_100hz": run["holding_100hz"],
        "worst_real_time_factor": run["worst_real_time_factor"],
        "ticks": ticks,
        "missed_ticks": missed,
        "missed_fraction": round(missed / ticks, 5) if ticks else None,
        "worst_missed_fraction": run["worst_missed_fraction"],
        "input_to_pose_server_p50_ms": server.get("p50_ms"),
        "input_to_pose_server_p95_ms": server.get("p95_ms"),
        "input_to_pose_server_p99_ms": server.get("p99_ms"),
        "latency_probes": server.get("n"),
        "viewer_frames_received_min": min(run.get("viewer_frames_received") or [0]),
        "load_average": [run["load_average_before"], run["load_average_after"]],
        "machine_physics_p50_us": run["machine_physics_p50_us"],
    }
    if hop is not None:
        trip = hop.get("input_round_trip", {})
        row["input_hop_round_trip_p50_ms"] = trip.get("p50_ms")
        row["input_hop_round_trip_p95_ms"] = trip.get("p95_ms")
        one_way = [node.get("p95_ms") for node in hop.get("one_way_by_node", []) if node.get("n")]
        row["one_way_p95_ms_by_node"] = one_way
        row["sessions_per_node"] = hop.get("sessions_per_node")
    return row


def sessions(
    counts: list[int], *, address: str, ray_nodes: list[int] | None = None,
    slots_per_node: int = DEFAULT_SLOTS_PER_NODE, seconds: float = 20.0, warmup_s: float = 4.0,
    probes: int = 40, task: str = "pick_place", worker_niceness: int | None = 0,
    log: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """``bench-sessions --ray``: for the process isolation and each Ray cluster, each session count
    in turn: :func:`~server.bench.live.concurrency` (holding 100 Hz, missed ticks) and
    :func:`~server.bench.live.latency` with ``probes`` moves under the other ``count - 1`` sessions'
    load (input → pose at the server), the Ray hop sampled meanwhile.

    Args:
        counts: Session counts.
        address: ``localN`` or a running cluster's address.
        ray_nodes: Node counts of local clusters, one after the other (``localN`` only).
        slots_per_node: ``session_slots`` of each local node.
        seconds: Measured window of each concurrency run, in [s].
        warmup_s: Warm-up before it, in [s].
        probes: Latency probes per count (0: no latency run).
        task: The scene.
        worker_niceness: The nice value of a local cluster's worker processes (the session
            actors); None keeps Ray's default, 15.
        log: Called with each series' capacity and each row as it is measured.
    """
    if min(counts) < 1:
        raise ConfigError(f"--sessions must all be at least 1, got {counts}")
    planned = targets(address, ray_nodes)
    # The first app a process serves gets its simulated viewers one frame each (the next ones all
    # of theirs), which would make the first series lighter than the others: a short run of one
    # session goes first, and its figures are dropped.
    concurrency(1, seconds=1.0, warmup_s=0.5, task=task)
    series = []
    rows = []
    for target in planned:
        with _cluster(target, slots_per_node, join=True, worker_niceness=worker_niceness):
            entry: dict[str, Any] = {"isolation": target.label, "runs": []}
            capacity = None
            if target.isolation == "ray":
                entry["capacity"] = _capacity(counts)
                capacity = entry["capacity"]["admitted"]
                if log is not None:
                    log({"isolation": target.label, "capacity": entry["capacity"]})
            for count in counts:
                if capacity is not None and count > capacity:
                    row = {"isolation": target.label, "sessions": count,
                           "not_run": f"the cluster admits {capacity} sessions"}
                    rows.append(row)
                    if log is not None:
                        log(row)
                    continue
                try:
                    with _sampling(target) as hop:
                        run = concurrency(count, seconds=seconds, warmup_s=warmup_s, task=task,
                                          isolation=target.isolation)
                    lat = latency(probes=probes, load_sessions=count - 1, task=task, isolation=target.isolation) \
                        if probes > 0 else None
                except RuntimeError as exc:  # the sessions did not all start: reported, the run goes on
                    rows.append({"isolation": target.label, "sessions": count, "failed": str(exc),
                                 "load_average": load_average()})
                    if log is not None:
                        log(rows[-1])
                    continue
                entry["runs"].append({"concurrency": run, "latency": lat, "hop": hop})
                rows.append(_summary(target.label, run, lat, hop))
                if log is not None:
                    log(rows[-1])
            series.append(entry)
    return {"bench": "sessions", "address": address, "slots_per_node": slots_per_node,
            "worker_niceness": worker_niceness, "seconds": seconds,
            "task": task, "table": rows, "series": series}


def pilot(
    protocol: str | Path, counts: list[int], *, address: str, ray_nodes: list[int] | None = None,
    slots_per_node: int = DEFAULT_SLOTS_PER_NODE, seed: int = 0, worker_niceness: int | None = 0,
    log: Callable[[Any], None] | None = None,
) -> dict[str, Any]:
    """``bench-pilot --ray``: the realtime pilot (:func:`server.bench.pilot.benchmark`) of each
    participant count against ``serve`` with its sessions in processes, then against ``serve --ray``
    on each cluster; the Ray hop is sampled from this process meanwhile."""
    from server.bench.pilot import benchmark
    from server.pilot.realtime import RealtimePilotError

    if min(counts) < 1:
        raise ConfigError(f"--participants must all be at least 1, got {counts}")
    rows = []
    runs = []
    for target in targets(address, ray_nodes):
        with _cluster(target, slots_per_node, join=target.isolation == "ray",
                      worker_niceness=worker_niceness) as cluster_address:
            capacity = _capacity(counts) if target.isolation == "ray" else None
            for count in counts:
                if capacity is not None and count > capacity["admitted"]:
                    rows.append({"isolation": target.label, "participants": count,
                                 "not_run": f"the cluster admits {capacity['admitted']} sessions"})
                    continue
                load_before = load_average()
                started = time.perf_counter()
                try:
                    with _sampling(target) as hop:
                        result = benchmark(protocol, participants=count, seed=seed, ray_address=cluster_address,
                                           log=log)
                except RealtimePilotError as exc:  # reported, the run goes on
                    rows.append({"isolation": target.label, "participants": count, "failed": str(exc),
                                 "load_average": [load_before, load_average()]})
                    if log is not None:
                        log(rows[-1])
                    continue
                load = result["load"]
                server = load.get("input_to_pose_server") or {}
                row = {
                    "isolation": target.label, "participants": count, "trials": load["trials"],
                    "trials_completed": load["trials_completed"], "ticks": load["ticks"],
                    "missed_ticks": load["missed_ticks"], "missed_fraction": load["missed_fraction"],
                    "real_time_factor": load["real_time_factor"],
                    "input_to_pose_server_p50_ms": server.get("p50_ms"),
                    "input_to_pose_server_p95_ms": server.get("p95_ms"),
                    "input_to_pose_server_p99_ms": server.get("p99_ms"),
                    "wall_s": round(time.perf_counter() - started, 1),
                    "load_average": [load_before, load_average()],
                }
                if hop is not None:
                    trip = hop.get("input_round_trip", {})
                    row["input_hop_round_trip_p50_ms"] = trip.get("p50_ms")
                    row["input_hop_round_trip_p95_ms"] = trip.get("p95_ms")
                    row["sessions_per_node"] = hop.get("sessions_per_node")
                if capacity is not None:
                    row["capacity"] = capacity["admitted"]
                rows.append(row)
                runs.append({"isolation": target.label, **result, "hop": hop})
                if log is not None:
                    log(row)
    return {"bench": "pilot", "address": address, "slots_per_node": slots_per_node,
            "worker_niceness": worker_niceness, "protocol": str(protocol),
            "table": rows, "runs": runs}


__all__ = ["DEFAULT_SLOTS_PER_NODE", "Target", "pilot", "sessions", "targets"]
