"""The headless pilot on this machine (one process) and on a 2-node local Ray cluster, same run.

Starts the tests' cluster (``ray.cluster_utils.Cluster``: a head and one node, one CPU and a
100 MB object store each, loopback only), runs ``pilot`` of the demo protocol with N simulated
participants locally and then with ``--ray`` on the cluster (fresh SQLite databases, same seed),
checks that both stored the same tick batches, stops the cluster and prints JSON.

Usage: PYTHONPATH=. .venv/bin/python benchmarks/cluster_pilot.py [N]   (default 4)
"""

from __future__ import annotations

import json
import os
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # before Ray is imported: loopback only

from ray.cluster_utils import Cluster  # noqa: E402

from server.cli import main  # noqa: E402
from server.core.config import get_settings  # noqa: E402
from server.live.measure import load_average  # noqa: E402

NODE = {"num_cpus": 1, "object_store_memory": 100 * 1024**2, "node_ip_address": "127.0.0.1"}
TICKS = "select t.participant_id, t.step_key, t.attempt, b.seq, b.data from tick_batches b join trials t on t.id = b.trial_id order by 1, 2, 3, 4"


def pilot(db: Path, participants: int, *extra: str) -> tuple[float, list]:
    started = time.perf_counter()
    code = main(["pilot", str(get_settings().demo_protocol), "--participants", str(participants), "--seed", "7",
                 "--db", f"sqlite:///{db}", "--json", *extra])
    wall = time.perf_counter() - started
    assert code == 0, f"pilot exited {code}"
    with sqlite3.connect(db) as connection:
        return wall, connection.execute(TICKS).fetchall()


def run(participants: int) -> dict:
    work = Path(tempfile.mkdtemp(prefix="teleop-cluster-bench-"))
    local_s, local_rows = pilot(work / "local.db", participants)
    cluster = Cluster(initialize_head=True, head_node_args={**NODE, "include_dashboard": False})
    try:
        cluster.add_node(**NODE)
        cluster.wait_for_nodes()
        ray_s, ray_rows = pilot(work / "ray.db", participants, "--ray", cluster.address)
    finally:
        cluster.shutdown()
    return {
        "participants": participants,
        "local_jobs_1_s": round(local_s, 1),
        "ray_2_nodes_s": round(ray_s, 1),
        "speed_up": round(local_s / ray_s, 2),
        "same_tick_batches": local_rows == ray_rows,
        "tick_batches": len(local_rows),
        "load_average": load_average(),
    }


if __name__ == "__main__":
    print(json.dumps(run(int(sys.argv[1]) if len(sys.argv) > 1 else 4), indent=2))
