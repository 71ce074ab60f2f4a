"""The batch work on a real two-node Ray cluster on this machine (``-m cluster``).

One module-scoped :class:`ray.cluster_utils.Cluster`: a head and one added node, one CPU and a
100 MB object store each, no dashboard, every node on 127.0.0.1. Each test joins it the way the CLI
does (``RayExecutor(address)`` / ``--ray ADDRESS``) and leaves again; the fixture stops the cluster.
The same seeds give the same results as the local run: the pilot's tick batches (the refactor
fingerprint of ``benchmarks/fingerprint.sh``), the screen's report, the trained weights and a recipe's
checkpoint.
"""

from __future__ import annotations

import json
import os
import re
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

# Before Ray is imported (it reads this once): a cluster on loopback. Without it Ray's clients
# replace 127.0.0.1 by this machine's network address, where no node of the test cluster listens.
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"

ray = pytest.importorskip("ray", reason="the cluster extra is not installed")

from ray.cluster_utils import Cluster  # noqa: E402

from models.checkpoint import read_checkpoint  # noqa: E402
from models.learned.synthetic import save_synthetic_demos  # noqa: E402
from models.recipes import RECIPES_FILE, build, entry_for, read_manifest, weights_sha256  # noqa: E402
from server.cli import main  # noqa: E402
from server.cluster.executor import RayExecutor  # noqa: E402
from server.core.config import get_settings  # noqa: E402
from server.kernel.errors import ConfigError  # noqa: E402

pytestmark = pytest.mark.cluster

NODE = {"num_cpus": 1, "object_store_memory": 100 * 1024**2, "node_ip_address": "127.0.0.1"}
LOOPBACK = ("127.0.0.1", "[::ffff:127.0.0.1]", "[::1]")
#: The tick batches with their trial's step, attempt, condition, success, outcome and duration, in
#: the order of benchmarks/fingerprint.sh: equal rows, equal fingerprint.
FINGERPRINT_SQL = """select t.step_key, t.attempt, t.condition, t.success, t.outcome, t.duration_s, b.data
    from tick_batches b join trials t on t.id = b.trial_id order by t.participant_id, t.step_key, t.attempt, b.seq"""


@pytest.fixture(scope="module")
def cluster():
    started = Cluster(initialize_head=True, head_node_args={**NODE, "include_dashboard": False})
    try:
        started.add_node(**NODE)
        started.wait_for_nodes()
        yield started
    finally:
        if ray.is_initialized():
            ray.shutdown()
        started.shutdown()


def where(seconds: float) -> str:
    """The node a task ran on (after holding its CPU for ``seconds``)."""
    time.sleep(seconds)
    return ray.get_runtime_context().get_node_id()


# The workers cannot import this test module: its functions travel by value.
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the process has gone
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, frontier = set(), [pid]
    while frontier:
        frontier = [child for parent in frontier for child in children.get(parent, [])]
        found.update(frontier)
    return found


def test_the_units_run_on_both_nodes(cluster):
    with RayExecutor(cluster.address) as executor:
        assert executor.width == 2
        nodes = {future.result() for future in [executor.submit(where, 1.0) for _ in range(4)]}
    assert nodes == {node["NodeID"] for node in ray_nodes(cluster)}
    assert len(nodes) == 2


def refuse(what: str) -> None:
    raise ConfigError(f"no such map: {what!r}")


def test_a_units_error_reaches_the_caller_as_itself(cluster):
    with RayExecutor(cluster.address) as executor:
        with pytest.raises(ConfigError) as raised:
            executor.submit(refuse, "nope").result()
    assert type(raised.value) is ConfigError and str(raised.value) == "no such map: 'nope'"


def ray_nodes(cluster) -> list[dict]:
    with RayExecutor(cluster.address):
        return [node for node in ray.nodes() if node["Alive"]]


def test_nothing_of_the_cluster_listens_beyond_loopback(cluster):
    with RayExecutor(cluster.address):
        ours = _descendants(os.getpid()) | {os.getpid()}
        listening = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True, check=True).stdout.splitlines()
        sockets = [(line.split()[3], line) for line in listening
                   if {int(pid) for pid in re.findall(r"pid=(\d+)", line)} & ours]
    assert any("gcs_server" in line for _, line in sockets), f"no cluster socket found among {listening}"
    exposed = [line for address, line in sockets if not address.startswith(LOOPBACK)]
    assert not exposed, "cluster processes listen beyond loopback:\n" + "\n".join(exposed)


def _pilot(tmp_path: Path, name: str, *extra: str) -> list[tuple]:
    db = tmp_path / f"{name}.db"
    code = main(["pilot", str(get_settings().demo_protocol), "--participants", "2", "--seed", "7",
                 "--db", f"sqlite:///{db}", "--json", *extra])
    assert code == 0
    with sqlite3.connect(db) as connection:
        return connection.execute(FINGERPRINT_SQL).fetchall()


def test_a_pilot_via_ray_stores_what_the_local_pilot_stores(cluster, tmp_path):
    local = _pilot(tmp_path, "local")
    assert local, "the local pilot stored no tick batches"
    assert _pilot(tmp_path, "ray", "--ray", cluster.address) == local


def test_a_screen_via_ray_reports_what_the_local_screen_reports(cluster, capsys):
    args = ["screen", "cartesian_ms", "--task", "pick_place", "--participants", "2", "--time-limit", "4", "--json"]
    assert main(args) == 0
    local = json.loads(capsys.readouterr().out)
    assert main([*args, "--ray", cluster.address]) == 0
    assert json.loads(capsys.readouterr().out) == local
    assert local["map_result"]["trials"] == 2


def test_train_seeds_via_ray_gives_the_same_weights(cluster, tmp_path, capsys):
    demos = tmp_path / "demos"
    save_synthetic_demos(demos, n_episodes=5, ticks_per_phase=60, seed=1)
    train = ["train", "scl", "--demos", str(demos), "--epochs", "3", "--seeds", "2", "--set", "hidden=[16,16]",
             "--set", "encoder_hidden=[16,16]", "--json"]
    runs = {}
    for name, extra in (("local", []), ("ray", ["--ray", cluster.address])):
        assert main([*train, "--out", str(tmp_path / f"{name}.pt"), *extra]) == 0
        runs[name] = json.loads(capsys.readouterr().out)
    def losses(run: dict) -> list[tuple]:
        return [(s["seed"], s["train_loss"], s["val_loss"]) for s in run["seeds"]]

    assert [seed for seed, *_ in losses(runs["ray"])] == [0, 1]
    assert losses(runs["ray"]) == losses(runs["local"])
    assert runs["ray"]["best_seed"] == runs["local"]["best_seed"]
    assert weights_sha256(read_checkpoint(tmp_path / "ray.pt")) == weights_sha256(read_checkpoint(tmp_path / "local.pt"))


def test_a_recipe_rebuilt_via_ray_has_the_shipped_weights(cluster, tmp_path):
    with RayExecutor(cluster.address) as executor:
        manifest = build(RECIPES_FILE, tmp_path, only=["pca_shelf.pt"], screen=False, executor=executor)
    rebuilt, shipped = entry_for(manifest, "pca_shelf.pt"), entry_for(read_manifest(), "pca_shelf.pt")
    assert rebuilt["weights_sha256"] == shipped["weights_sha256"]
    assert rebuilt["verify"] == shipped["verify"]
    assert manifest["build"]["jobs"] == 2


def test_an_address_where_nothing_listens_is_named_at_once(capsys):
    """Ray itself retries an unreachable head for minutes; the commands say so in one line."""
    from tests.e2e.support import free_port

    with pytest.raises(ConfigError, match=r"nothing answers at the Ray address '127\.0\.0\.1:\d+'"):
        RayExecutor(f"127.0.0.1:{free_port()}")
    with pytest.raises(ConfigError, match="HOST:PORT"):
        RayExecutor("headnode")
    assert not ray.is_initialized()
    assert main(["serve", "--ray", f"127.0.0.1:{free_port()}", "--db", "sqlite:///:memory:", "--no-demo"]) != 0
    assert "nothing answers at the Ray address" in capsys.readouterr().err
