"""The study builder: problems at their YAML lines, the plan preview, checkpoint picking, the
check that protects enrolled participants, and the dashboard pages (roles, create, publish)."""

from __future__ import annotations

import html
import re
import shutil
from pathlib import Path

import pytest
import yaml
from fastapi.testclient import TestClient

from server.core.config import SHIPPED_CHECKPOINT_DIR
from server.protocols import ProtocolError, build_plan, load_protocol, parse_protocol
from server.protocols.diagnostics import checkpoint_slots, diagnose, fill_checkpoint
from server.protocols.preview import MAX_SEQUENCES_SHOWN, preview
from server.services import accounts, audit, enrolment, studies
from server.services.checkpoints import catalog, fitting
from server.services.errors import ConflictError
from tests.e2e.support import build_app, make_settings
from tests.test_api import api, create_demo  # noqa: F401 (a fixture)
from tests.test_api import login as api_login

ROOT = Path(__file__).resolve().parents[1]
DEMO = (ROOT / "study_protocols" / "demo.yaml").read_text()
ORIGIN = {"origin": "http://testserver"}
PASSWORD = "correct horse battery staple"
LEARNED = {"scl", "pca", "dpc", "cae", "noah", "ae_loss"}


def line_containing(text: str, fragment: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), start=1) if fragment in line)


def two_errors(text: str = DEMO) -> str:
    return text.replace("robot: panda", "robot: pandaa", 1).replace(
        "test: {trials: 1, time_limit_s: 60}", "test: {trials: 1, time_limit_s: -60}")


# --- problems at their lines ---------------------------------------------------------------------


def test_problems_are_at_their_lines_with_the_command_lines_messages():
    bad = two_errors()
    diagnosis = diagnose(bad)
    assert not diagnosis.valid
    assert [(p.line, p.path) for p in diagnosis.problems] == [
        (line_containing(bad, "robot: pandaa"), "robot"),
        (line_containing(bad, "time_limit_s: -60"), "blocks.0.test.time_limit_s"),
    ]
    with pytest.raises(ProtocolError) as cli:
        parse_protocol(bad)
    for problem in diagnosis.problems:
        assert f"  {problem.path}: {problem.message}\n" in str(cli.value) + "\n"


def test_an_unknown_key_points_at_itself_and_a_missing_one_at_its_mapping():
    bad = DEMO.replace("    training: {trials: 0}\n", "    trainnig: {trials: 0}\n").replace("practice:\n  task: practice_blocks\n", "practice:\n")
    problems = {p.path: p for p in diagnose(bad).problems}
    assert problems["blocks.0"].line == line_containing(bad, "trainnig:")
    assert problems["blocks.0"].message.startswith("unknown field(s) 'trainnig'; valid fields: id, task")
    assert problems["practice.task"].line == line_containing(bad, "practice:")
    assert problems["practice.task"].message == "Field required"


def test_text_that_is_not_yaml_reports_where_the_parser_stopped():
    (problem,) = diagnose("name: x\nblocks: [1,\nrobot: panda\n").problems
    # The parser stops at the end of the text; the problem is the sequence left open on line 2.
    assert problem.path == "(YAML)" and problem.line == 2 and problem.message.startswith("not valid YAML")
    (twice,) = diagnose(DEMO.replace("robot: panda\n", "robot: panda\nrobot: gen3_lite\n", 1)).problems
    assert twice.line == line_containing(DEMO, "robot: panda") + 1 and "key 'robot' appears twice" in twice.message


# --- the plan preview ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["demo", "dpc_controllability", "odd_maps_pick_pour_place"])
def test_the_preview_shows_the_sequences_enrolment_hands_out(name):
    protocol, _ = load_protocol(ROOT / "study_protocols" / f"{name}.yaml")
    seed = 11
    plan = preview(protocol, seed)
    assert [c.name for c in plan.cohorts] == [d.name for d in protocol.designs()]
    for cohort in plan.cohorts:
        for view in cohort.sequences:
            participant = build_plan(protocol, cohort.name, view.sequence, seed)
            assert view.blocks == [(b.block_id, b.labels) for b in participant.blocks if b.position > 0]
        first = build_plan(protocol, cohort.name, 0, seed)
        assert cohort.balance.sequences == first.sequence_count == len(cohort.sequences)
        trials = [s for s in first.steps if s.kind == "trial"]
        assert cohort.duration.trials == len(trials)
        assert cohort.duration.trials_s == pytest.approx(sum(s.time_limit_s for s in trials))


def many_orders() -> str:
    """The demo with seven conditions in random permutations: 7! = 5040 orders."""
    return DEMO.replace("condition_order: williams", "condition_order: random_permutations").replace(
        "      - map: joint_ms\n        n_modes: 4\n",
        "      - map: joint_ms\n        n_modes: 4\n"
        + "".join(f"      - map: joint_ms\n        name: joint_{k}\n        n_modes: 4\n" for k in range(4)))


def test_a_design_with_thousands_of_orders_lists_only_the_first():
    (cohort,) = preview(parse_protocol(many_orders()), 1).cohorts
    (block,) = cohort.blocks
    assert (block.order_row_count, cohort.balance.sequences) == (5040, 5040)  # 7 conditions: 7!
    assert len(block.order_rows) == len(cohort.sequences) == MAX_SEQUENCES_SHOWN


def test_the_preview_says_how_the_target_n_falls_on_the_sequences():
    protocol, _ = load_protocol(ROOT / "study_protocols" / "dpc_controllability.yaml")
    balance = {c.name: c.balance for c in preview(protocol, 3).cohorts}
    one_mode = balance["kinova_dpc_vs_1mode"]  # Williams rows of 3 (6) × 2 blocks' orders... = 12 sequences
    assert (one_mode.sequences, one_mode.target_n) == (12, 11)
    assert (one_mode.per_sequence, one_mode.left_over, one_mode.balanced, one_mode.balanced_n) == (0, 11, False, 12)
    pca = balance["franka_dpc_vs_pca"]
    assert (pca.sequences, pca.target_n, pca.per_sequence, pca.balanced) == (2, 10, 5, True)


# --- checkpoints ---------------------------------------------------------------------------------


def test_a_listed_checkpoint_goes_into_the_text_at_its_condition():
    (slot,) = checkpoint_slots(DEMO, LEARNED)
    assert (slot.where, slot.map, slot.robot, slot.current) == ("block pick_place, condition scl", "scl", "panda", "scl_pick_place.pt")
    assert slot.line == line_containing(DEMO, "checkpoint: scl_pick_place.pt")
    swapped = parse_protocol(fill_checkpoint(DEMO, slot, "scl_pouring.pt"))
    assert swapped.blocks[0].conditions[2].checkpoint == "scl_pouring.pt"
    # A condition without the key gets one, in block and in flow style.
    for written in ("      - map: scl\n        name: scl\n", "      - {map: scl, name: scl}\n"):
        text = DEMO.replace("      - map: scl\n        checkpoint: scl_pick_place.pt\n", written)
        (empty,) = checkpoint_slots(text, LEARNED)
        assert empty.current is None
        assert "set its 'checkpoint'" in str(diagnose(text).problems)
        filled = parse_protocol(fill_checkpoint(text, empty, "scl_pick_place.pt"))
        assert filled.blocks[0].conditions[2].checkpoint == "scl_pick_place.pt"


def test_the_checkpoints_that_fit_carry_the_manifests_figures(tmp_path):
    import json

    manifest = json.loads((SHIPPED_CHECKPOINT_DIR / "manifest.json").read_text())
    entry = next(e for e in manifest["checkpoints"] if e["file"] == "scl_pick_place.pt")
    shipped = {c.file: c for c in fitting(catalog(SHIPPED_CHECKPOINT_DIR), "scl", "panda")}
    assert set(shipped) == {e["file"] for e in manifest["checkpoints"] if e["map"] == "scl" and e["robot"] == "panda"}
    info = shipped["scl_pick_place.pt"]
    assert (info.train_loss, info.val_loss, info.val_relative_error) == (entry["train_loss"], entry["val_loss"], entry["val_relative_error"])
    assert (info.verify_passed, info.screen_success, info.screen_trials) == (entry["verify_passed"], entry["screen"]["success_rate"], entry["screen"]["trials"])
    assert fitting(catalog(SHIPPED_CHECKPOINT_DIR), "scl", "gen3_lite") == []
    # A directory without a manifest still lists its readable checkpoints, without figures.
    (tmp_path / "mine").mkdir()
    shutil.copy(SHIPPED_CHECKPOINT_DIR / "dpc_shelf.pt", tmp_path / "mine" / "dpc_own.pt")
    (tmp_path / "notes.pt").write_text("not a checkpoint")
    (own,) = catalog(tmp_path)
    assert (own.file, own.map, own.robot, own.in_manifest, own.train_loss) == ("mine/dpc_own.pt", "dpc", "gen3_lite", False, None)


# --- enrolled participants -----------------------------------------------------------------------


@pytest.fixture
def db(tmp_path):
    app = build_app(make_settings(tmp_path))
    with app.state.session_factory() as session:
        yield session


def test_a_version_that_would_break_enrolled_participants_is_refused_naming_them(db):
    protocol = parse_protocol(DEMO)
    study = studies.create_study(db, protocol, DEMO, actor="test", seed=5)
    assert studies.enrolled_conflicts(db, study, parse_protocol(DEMO.replace("williams", "fixed"))) == []  # nobody yet
    enrolment.enroll(db, study, 2, actor="test", base_url="http://x")
    refusals = {
        "williams": ("fixed", "changes its counterbalancing (block_order or condition_order)"),
        "checkpoint: scl_pick_place.pt": ("checkpoint: scl_pouring.pt", "block 'pick_place''s conditions (name, map, checkpoint"),
        "id: pick_place\n": ("id: pick_and_place\n", "its blocks (id, task, robot) from [('pick_place', 'pick_place', 'panda')]"),
    }
    for old, (new, reason) in refusals.items():
        with pytest.raises(ConflictError) as refused:
            studies.update_protocol(db, study, parse_protocol(DEMO.replace(old, new, 1)), DEMO, actor="test")
        assert "would break participants already enrolled: cohort 'main' has 2 enrolled participant(s) (P0001, P0002)" in str(refused.value)
        assert reason in str(refused.value)
    # Texts, trial counts and time limits may change: enrolled participants keep their plan.
    changed = DEMO.replace("test: {trials: 1, time_limit_s: 60}", "test: {trials: 2, time_limit_s: 45}")
    assert studies.update_protocol(db, study, parse_protocol(changed), changed, actor="test").version == 2
    # Withdrawn participants hold nothing back.
    for code in ("P0001", "P0002"):
        enrolment.withdraw(db, enrolment.get_participant(db, study, code), actor="test")
    assert studies.update_protocol(db, study, parse_protocol(DEMO.replace("williams", "fixed")), DEMO, actor="test").version == 3


def test_the_api_refuses_the_same_version_with_409(api):
    headers = api_login(api, "experimenter")
    create_demo(api, headers)
    api.post("/api/studies/demo/participants", json={"n": 1}, headers=headers)
    refused = api.put("/api/studies/demo/protocol", json={"protocol_yaml": DEMO.replace("williams", "fixed")}, headers=headers)
    assert refused.status_code == 409
    assert "cohort 'main' has 1 enrolled participant(s) (P0001) and this version changes its counterbalancing" in refused.json()["detail"]
    assert api.get("/api/studies/demo/protocol", headers=headers).json()["version"] == 1


# --- the dashboard pages -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    app = build_app(make_settings(tmp_path_factory.mktemp("builder")))
    with TestClient(app) as client:
        with app.state.session_factory() as session:
            for name, role in (("erin", "experimenter"), ("ana", "analyst")):
                accounts.create_user(session, username=name, role=role, password=PASSWORD, actor="test")
        yield client, app


def login(client, username: str) -> None:
    client.cookies.clear()
    response = client.post("/dashboard/login", data={"username": username, "password": PASSWORD}, headers=ORIGIN,
                           follow_redirects=False)
    assert response.status_code == 303


def post(client, url: str, text: str, action: str, **extra):
    return client.post(url, data={"protocol_yaml": text, "action": action, **extra}, headers=ORIGIN, follow_redirects=False)


def textarea(page: str) -> str:
    return html.unescape(re.search(r'<textarea id="protocol-yaml"[^>]*>(.*?)</textarea>', page, re.S).group(1))


def test_only_admins_and_experimenters_reach_the_builder(dash):
    client, _ = dash
    client.cookies.clear()
    assert client.get("/dashboard/builder", follow_redirects=False).headers["location"] == "/dashboard/login"
    assert post(client, "/dashboard/builder", DEMO, "check").status_code == 401
    login(client, "ana")
    assert "Study builder" not in client.get("/dashboard").text
    for url in ("/dashboard/builder", "/dashboard/builder/studies/1"):
        refused = client.get(url)
        assert refused.status_code == 403 and "Role &#39;analyst&#39; may not open this page" in refused.text
        assert post(client, url, DEMO, "check").status_code == 403
    login(client, "erin")
    assert 'id="nav-builder"' in client.get("/dashboard").text
    cross = client.post("/dashboard/builder", data={"protocol_yaml": DEMO}, headers={"origin": "http://evil.example"})
    assert cross.status_code == 403


def test_the_builder_checks_previews_and_creates(dash):
    client, app = dash
    login(client, "erin")
    start = client.get("/dashboard/builder?start=demo.yaml")
    assert start.status_code == 200 and textarea(start.text) == DEMO
    assert "no shipped protocol 'nope.yaml'" in html.unescape(client.get("/dashboard/builder?start=nope.yaml").text)
    bad = two_errors().replace("\n", "\r\n")  # as a browser posts a textarea
    checked = post(client, "/dashboard/builder", bad, "check")
    assert checked.status_code == 422 and textarea(checked.text) == two_errors()  # nothing lost
    lines = [line_containing(two_errors(), "robot: pandaa"), line_containing(two_errors(), "time_limit_s: -60")]
    assert re.findall(r'<li data-line="(\d+)" data-path="([^"]+)"', checked.text) == [(str(lines[0]), "robot"), (str(lines[1]), "blocks.0.test.time_limit_s")]
    marked = re.findall(r'<div id="L(\d+)" class="(bad|near)">', checked.text)
    assert [int(n) for n, kind in marked if kind == "bad"] == lines  # each with two lines either side
    assert [int(n) for n, _ in marked] == [n for line in lines for n in range(line - 2, line + 3)]

    named = DEMO.replace("name: demo\n", "name: built\n").replace("seed: 20240601\n", "")
    previewed = post(client, "/dashboard/builder", named, "preview")
    assert previewed.status_code == 200 and 'id="valid"' in previewed.text
    seed = int(re.search(r'name="seed" id="seed" value="(\d+)"', previewed.text).group(1))  # drawn, kept for create
    protocol = parse_protocol(named)
    rows = re.findall(r'<tr data-sequence="(\d+)"><td>\d+</td><td data-block="pick_place">pick_place: ([^<]+)</td>', previewed.text)
    assert [(int(s), labels.split(" → ")) for s, labels in rows] == [
        (s, build_plan(protocol, "main", s, seed).blocks[1].labels) for s in range(6)]
    assert 'data-file="scl_pick_place.pt" class="chosen"' in previewed.text and "3/3 (100 %)" in previewed.text

    bad_seed = post(client, "/dashboard/builder", named, "create", seed="12x")
    assert bad_seed.status_code == 200 and "seed must be an integer" in bad_seed.text  # not created, text kept
    assert textarea(bad_seed.text) == named
    created = post(client, "/dashboard/builder", named, "create", seed=str(seed))
    assert created.status_code == 303
    with app.state.session_factory() as session:
        study = studies.get_study(session, "built")
        assert created.headers["location"] == f"/dashboard/studies/{study.id}"
        assert (study.seed, studies.latest_version(session, study).source) == (seed, named)
        assert audit.entries(session, study_id=study.id)[0].actor == "user:erin"
    again = post(client, "/dashboard/builder", named, "create")
    assert again.status_code == 409 and "a study named &#39;built&#39; already exists" in again.text and textarea(again.text) == named


def test_a_new_version_shows_its_diff_refuses_breaking_changes_and_is_audited(dash):
    client, app = dash
    login(client, "erin")
    text = DEMO.replace("name: demo\n", "name: versioned\n")
    study_url = post(client, "/dashboard/builder", text, "create").headers["location"]
    study_id = int(study_url.rsplit("/", 1)[1])
    assert client.post(f"{study_url}/enrol", data={"n": "1"}, headers=ORIGIN).status_code == 200
    url = f"/dashboard/builder/studies/{study_id}"
    assert textarea(client.get(url).text) == text and 'id="edit-protocol"' in client.get(study_url).text

    breaking = text.replace("condition_order: williams", "condition_order: fixed")
    compared = post(client, url, breaking, "compare")
    assert compared.status_code == 200 and '<span class="del">-    condition_order: williams</span>' in compared.text
    assert "cohort &#39;main&#39; has 1 enrolled participant(s) (P0001)" in compared.text
    refused = post(client, url, breaking, "publish")
    assert refused.status_code == 409 and "Not published." in refused.text

    retitled = text.replace("title: Robot teleoperation demo\n", "title: Robot teleoperation, second run\n")
    published = post(client, url, retitled, "publish")
    assert published.status_code == 200 and "Published protocol version 2" in published.text
    assert '<span class="add">+title: Robot teleoperation, second run</span>' in published.text
    with app.state.session_factory() as session:
        study = studies.get_study(session, study_id)
        assert studies.latest_version(session, study).version == 2
        last = audit.entries(session, study_id=study_id)[-1]
        assert (last.action, last.actor) == ("study.protocol_update", "user:erin")


def test_bad_builder_input_gets_a_clear_answer(dash):
    client, _ = dash
    login(client, "erin")
    empty = post(client, "/dashboard/builder", "  ", "check")
    assert empty.status_code == 422 and "the protocol is empty" in empty.text
    seed = post(client, "/dashboard/builder", DEMO, "preview", seed="-3")
    assert "seed must be an integer in [0, 2**63), got &#39;-3&#39;" in seed.text
    huge = post(client, "/dashboard/builder", "#" * (600 * 1024), "check")
    assert huge.status_code == 413 and "the builder takes at most" in huge.text
    assert client.get("/dashboard/builder/studies/999").status_code == 404
    assert yaml.safe_load(textarea(client.get("/dashboard/builder?start=demo.yaml").text))["name"] == "demo"


def test_the_preview_page_of_a_large_design_lists_the_first_sequences(dash):
    client, _ = dash
    login(client, "erin")
    page = post(client, "/dashboard/builder", many_orders(), "preview").text
    assert f"The first {MAX_SEQUENCES_SHOWN} of 5040 sequences are listed." in page
    assert "random_permutations (5040 rows:" in page and "; …)" in page
    assert len(re.findall(r'<tr data-sequence="', page)) == MAX_SEQUENCES_SHOWN
