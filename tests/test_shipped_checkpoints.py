"""The trained action maps that ship with the package: every checkpoint a shipped protocol names is
there, matches its recipe and its manifest, and still has the properties its design claims; the
recipes rebuild the same weights; the protocols that use them work from any folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from models.checkpoint import action_map_from_payload, read_checkpoint
from models.recipes import (
    RECIPES_FILE,
    build,
    entry_for,
    file_sha256,
    load_recipes,
    read_manifest,
    weights_sha256,
)
from models.verify import verify_action_map
from server.core.config import SHIPPED_CHECKPOINT_DIR, Settings
from server.kernel.errors import ConfigError
from server.protocols import ProtocolError, load_protocol
from server.sim.demos import DemoSet, Episode
from server.sim.kinematics import robot_info

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = sorted((ROOT / "study_protocols").glob("*.yaml"))
RECIPES = load_recipes()
MANIFEST = read_manifest()
FILES = [c.file for c in RECIPES.checkpoints]
CLI = Path(sys.executable).with_name("teleop-study")


def protocol_checkpoints(path: Path) -> set[str]:
    protocol, _ = load_protocol(path)
    names = set()
    for design in protocol.designs():
        for block in design.blocks:
            names |= {c.checkpoint for c in block.conditions if c.checkpoint}
        if design.practice is not None and design.practice.checkpoint:
            names.add(design.practice.checkpoint)
    return names


def test_the_default_checkpoint_dir_is_the_packages_own(monkeypatch, tmp_path):
    monkeypatch.delenv("TELEOP_CHECKPOINT_DIR", raising=False)
    assert Settings().checkpoint_dir == SHIPPED_CHECKPOINT_DIR == Path(RECIPES_FILE).parent
    assert SHIPPED_CHECKPOINT_DIR.is_absolute()
    monkeypatch.setenv("TELEOP_CHECKPOINT_DIR", str(tmp_path))
    assert Settings().checkpoint_dir == tmp_path


@pytest.mark.parametrize("path", PROTOCOLS, ids=lambda p: p.stem)
def test_every_checkpoint_a_shipped_protocol_names_ships(path):
    load_protocol(path, checkpoint_dir=SHIPPED_CHECKPOINT_DIR)  # raises naming a missing file
    for name in protocol_checkpoints(path):
        assert name in FILES, f"{path.name} names {name}, which has no recipe in {RECIPES_FILE}"


def test_a_missing_checkpoint_is_refused_with_its_path(tmp_path):
    with pytest.raises(ProtocolError, match=r"checkpoint 'scl_pouring.pt' not found at .*scl_pouring.pt"):
        load_protocol(ROOT / "study_protocols" / "scl_vs_ms_pouring.yaml", checkpoint_dir=tmp_path)


def test_recipes_manifest_and_files_agree():
    named = set().union(*(protocol_checkpoints(p) for p in PROTOCOLS))
    assert set(FILES) == named, "every recipe is used by a shipped protocol and every named checkpoint has one"
    assert [e["file"] for e in MANIFEST["checkpoints"]] == FILES
    assert MANIFEST["recipes_sha256"] == file_sha256(RECIPES_FILE), (
        "recipes.yaml changed since the checkpoints were built: run `make checkpoints`"
    )
    on_disk = {p.name for p in SHIPPED_CHECKPOINT_DIR.glob("*.pt")}
    assert on_disk == set(FILES)
    total = sum((SHIPPED_CHECKPOINT_DIR / f).stat().st_size for f in FILES)
    total += sum(p.stat().st_size for p in (SHIPPED_CHECKPOINT_DIR / "states").glob("*.npz"))
    assert total < 20 * 2**20
    readme = (SHIPPED_CHECKPOINT_DIR / "README.md").read_text()
    assert all(f"`{f}`" in readme for f in FILES)
    # Every map was screened against the baseline on its task, with the recipe's participants.
    participants = RECIPES.checks.screen_participants
    for entry in MANIFEST["checkpoints"]:
        assert entry["screen"]["trials"] == participants, entry["file"]
        assert MANIFEST["baselines"][f"{entry['task']}/{entry['robot']}"]["trials"] == participants
    assert set(MANIFEST["demonstrations"]) == {c.demos for c in RECIPES.checkpoints}


def test_the_odd_maps_share_one_schedule():
    """§4.1.3: NOAH, AE (Loss) and SCL were trained with the same hyper-parameters."""
    odd = [entry_for(MANIFEST, f) for f in ("noah_pick_pour_place.pt", "ae_loss_pick_pour_place.pt", "scl_pick_pour_place.pt")]
    keys = ("epochs", "learning_rate", "batch_size")
    assert len({tuple(e["config"][k] for k in keys) for e in odd}) == 1
    assert len({tuple(e["seeds_tried"]) for e in odd}) == 1
    assert odd[0]["config"]["learning_rate"] == 1e-3


@pytest.mark.parametrize("file", FILES)
def test_a_shipped_checkpoint_is_its_recipe_and_keeps_its_claims(file):
    recipe = RECIPES.get(file)
    demos = RECIPES.demonstrations[recipe.demos]
    entry = entry_for(MANIFEST, file)
    path = SHIPPED_CHECKPOINT_DIR / file
    assert file_sha256(path) == entry["sha256"]
    payload = read_checkpoint(path)
    assert (payload["map"], payload["task"], payload["robot"]) == (recipe.map, demos.task, demos.robot)
    assert payload["trained"] is True
    assert weights_sha256(payload) == entry["weights_sha256"]
    action_map = action_map_from_payload(payload, source=file)
    # The states verify checked at build time, so the same checks run again without the demonstrations.
    states = np.load(SHIPPED_CHECKPOINT_DIR / entry["verify_states_file"])["q"]
    info = robot_info(demos.robot)
    episode = Episode(t=np.arange(len(states)) * 0.01, q=states, qdot=np.zeros_like(states),
                      gripper=np.zeros(len(states)), ee_pos=np.zeros((len(states), 3)))
    demo_set = DemoSet(task=demos.task, robot=demos.robot, joint_names=list(info.joint_names),
                       tick_rate_hz=100.0, source="shipped states", episodes=[episode])
    report = verify_action_map(action_map, demo_set, max_states=len(states), seed=MANIFEST["checks"]["verify_seed"])
    assert not report.failed, report.format()
    assert {c.name: c.status for c in report.checks} == {k: v["status"] for k, v in entry["verify"].items()}
    claimed = {c.name for c in report.checks if c.claimed}
    assert {"finite", *action_map.claims} <= claimed


def test_a_recipe_rebuilds_the_same_weights(tmp_path):
    """The PCA on the shelf demonstrations, from scratch: expert episodes, fit, verify."""
    manifest = build(RECIPES_FILE, tmp_path, jobs=1, only=["pca_shelf.pt"], screen=False)
    rebuilt = entry_for(manifest, "pca_shelf.pt")
    assert rebuilt["weights_sha256"] == entry_for(MANIFEST, "pca_shelf.pt")["weights_sha256"]
    assert rebuilt["verify"] == entry_for(MANIFEST, "pca_shelf.pt")["verify"]
    assert json.loads((tmp_path / "manifest.json").read_text())["checkpoints"] == [rebuilt]


def test_a_bad_recipe_names_the_field(tmp_path):
    bad = tmp_path / "recipes.yaml"
    bad.write_text(RECIPES_FILE.read_text().replace("schedule: closed_form", "schedule: no_such", 1))
    with pytest.raises(ConfigError, match=r"no schedule named 'no_such'"):
        load_recipes(bad)
    bad.write_text(RECIPES_FILE.read_text().replace("episodes: 10", "episodes: 1", 1))
    with pytest.raises(ConfigError, match=r"demonstrations\.table_cleaning_panda\.episodes: Input should be greater than or equal to 2"):
        load_recipes(bad)


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(CLI), *args], capture_output=True, text=True, cwd=cwd, timeout=180)


def test_shipped_protocols_validate_and_create_from_any_folder(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    url = f"sqlite:///{tmp_path / 'studies.db'}"
    assert run_cli("db", "upgrade", "--db", url, cwd=elsewhere).returncode == 0
    for cwd in (ROOT, elsewhere):
        for path in PROTOCOLS:
            checked = run_cli("protocol", "validate", str(path), "--check-files", "--json", cwd=cwd)
            assert checked.returncode == 0, checked.stderr
            assert json.loads(checked.stdout)["checkpoints_checked"] is True
    for path in PROTOCOLS:
        created = run_cli("study", "create", str(path), "--db", url, "--json", cwd=elsewhere)
        assert created.returncode == 0, created.stderr
        assert json.loads(created.stdout)["name"] == path.stem


@pytest.mark.postgres
def test_shipped_protocols_create_on_postgresql(postgres_url, tmp_path):
    assert run_cli("db", "upgrade", "--db", postgres_url, cwd=tmp_path).returncode == 0
    for path in PROTOCOLS:
        created = run_cli("study", "create", str(path), "--db", postgres_url, "--json", cwd=tmp_path)
        assert created.returncode == 0, created.stderr
