"""``bench-sessions --ray`` and ``bench-pilot --ray``: the options, the series they compare, and
one tiny run end to end on a 2-node local cluster (``-m cluster``). Structure and sanity only, no
speed: the figures are the benchmark's to report."""

from __future__ import annotations

import pytest

from server.cli import build_parser
from server.kernel.errors import ConfigError


def test_the_cluster_options_parse():
    parser = build_parser()
    args = parser.parse_args(["bench-sessions", "--sessions", "4", "8", "--ray", "local2", "--ray-nodes", "1", "2",
                              "--slots-per-node", "3", "--probes", "5", "--seconds", "15"])
    assert (args.cluster_address, args.ray_nodes, args.slots_per_node, args.probes) == ("local2", [1, 2], 3, 5)
    assert args.sessions == [4, 8] and args.seconds == 15.0
    # Not the `ray` attribute, which would make the CLI hand the command a Ray executor.
    assert not hasattr(args, "ray")
    args = parser.parse_args(["bench-pilot", "--participants", "4", "--ray", "10.0.0.1:6379"])
    assert (args.cluster_address, args.ray_nodes, args.slots_per_node) == ("10.0.0.1:6379", None, 4)
    args = parser.parse_args(["bench-sessions"])
    assert args.cluster_address is None and args.probes == 40


def test_the_series_are_the_process_isolation_then_each_cluster():
    pytest.importorskip("ray", reason="the cluster extra is not installed")
    from server.bench.cluster import Target, targets
    from server.cluster.local import local_nodes

    assert [local_nodes(a) for a in ("local2", " local1 ", "local", "auto", "127.0.0.1:6379")] == [2, 1, None, None, None]
    with pytest.raises(ConfigError, match="at least one node"):
        local_nodes("local0")
    assert targets("local2") == [Target("process"), Target("ray", nodes=2)]
    assert [t.label for t in targets("local2", [1, 2])] == ["process", "ray, 1 node", "ray, 2 nodes"]
    assert targets("127.0.0.1:6379") == [Target("process"), Target("ray", address="127.0.0.1:6379")]
    with pytest.raises(ConfigError, match=r"--ray-nodes needs a local cluster \(--ray local2\), not 'auto'"):
        targets("auto", [1, 2])
    with pytest.raises(ConfigError, match="--ray-nodes must all be at least 1"):
        targets("local2", [0, 2])


@pytest.mark.cluster
def test_a_tiny_ray_benchmark_compares_both_isolations_end_to_end():
    ray = pytest.importorskip("ray", reason="the cluster extra is not installed")
    from server.bench.cluster import sessions

    rows = []
    result = sessions([1], address="local2", slots_per_node=1, seconds=2.0, warmup_s=1.0, probes=3, log=rows.append)

    assert [row["isolation"] for row in result["table"]] == ["process", "ray, 2 nodes"]
    for row in result["table"]:
        assert row["sessions"] == 1 and row["ticks"] > 0 and 0 <= row["missed_ticks"] <= row["ticks"]
        assert 0.5 < row["worst_real_time_factor"] < 1.5
        assert row["latency_probes"] == 3 and 0 < row["input_to_pose_server_p95_ms"] < 1000
        assert 5 < row["machine_physics_p50_us"] < 50_000  # the machine's speed, timed before the run
    process, on_ray = result["table"]
    assert "input_hop_round_trip_p95_ms" not in process
    assert 0 < on_ray["input_hop_round_trip_p50_ms"] <= on_ray["input_hop_round_trip_p95_ms"] < 1000
    assert len(on_ray["one_way_p95_ms_by_node"]) == 2 and sum(on_ray["sessions_per_node"]) == 1

    # The cluster admits the sum of its nodes' slots, and refuses the next session.
    capacity = result["series"][1]["capacity"]
    assert (capacity["nodes"], capacity["session_slots"]) == (2, 2.0)
    assert (capacity["admitted"], capacity["refused_next"], capacity["per_node"]) == (2, True, [1, 1])
    assert rows[1] == {"isolation": "ray, 2 nodes", "capacity": capacity}
    # The run stopped its cluster and left it.
    assert not ray.is_initialized()


def _nice() -> int:
    import os

    return os.nice(0)


@pytest.mark.cluster
def test_a_local_clusters_workers_run_at_the_niceness_asked_for():
    ray = pytest.importorskip("ray", reason="the cluster extra is not installed")
    import os
    import sys

    from server.cluster.local import NICENESS_ENV, local_cluster

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this module
    before = os.environ.get(NICENESS_ENV)
    with local_cluster(1, 1, worker_niceness=3) as address:
        ray.init(address=address)
        assert ray.get(ray.remote(num_cpus=0)(_nice).remote(), timeout=60) == 3
    assert not ray.is_initialized() and os.environ.get(NICENESS_ENV) == before
