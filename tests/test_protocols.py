"""Protocol files: schema, names, the shipped thesis protocols, counterbalancing and plans."""

from __future__ import annotations

import collections
import itertools
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from server.protocols import (
    CohortCount,
    KnownNames,
    MapInfo,
    ProtocolError,
    TaskInfo,
    build_plan,
    choose_cohort,
    cohort_sequence_count,
    factor_orders,
    load_protocol,
    parse_protocol,
    rows_for_sequence,
    williams_square,
)
from server.protocols.counterbalance import derived_rng
from server.protocols.instruments import INSTRUMENTS, SurveyAnswerError, get_instrument
from server.protocols.schema import Counterbalance

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL_DIR = ROOT / "study_protocols"
SHIPPED = ["demo", "scl_vs_pca_cae", "scl_vs_ms_pouring", "odd_maps_pick_pour_place", "dpc_controllability"]


def fake_names() -> KnownNames:
    """Registries for schema tests, independent of which plug-ins exist."""

    def build(config: dict) -> dict:
        unknown = set(config) - {"n_modes", "speed"}
        if unknown:
            raise ValueError(f"unknown config field(s) {sorted(unknown)}")
        return config

    return KnownNames(
        tasks={"reach": TaskInfo(time_limit_s=45.0), "stack": TaskInfo(time_limit_s=90.0), "warmup": TaskInfo(30.0)},
        robots=frozenset({"arm7", "arm6"}),
        maps={
            "ms": MapInfo(frozenset({"speed"}), needs_checkpoint=False, build_config=build),
            "learned": MapInfo(
                frozenset({"n_modes", "speed"}), needs_checkpoint=True, build_config=build,
                runtime_fields=frozenset({"n_modes"}),
            ),
        },
    )


def minimal(**overrides) -> dict:
    data = {
        "name": "mini",
        "title": "Mini",
        "robot": "arm7",
        "consent": "ok?",
        "instructions": "go",
        "practice": {"task": "warmup", "map": "ms"},
        "blocks": [
            {
                "id": "main",
                "task": "reach",
                "condition_order": "williams",
                "conditions": [{"map": "ms"}, {"map": "learned", "checkpoint": "l.pt", "n_modes": 2}],
                "test": {"trials": 2},
            }
        ],
    }
    data.update(overrides)
    return data


def problems(data: dict, **kwargs) -> str:
    with pytest.raises(ProtocolError) as info:
        parse_protocol(data, names=fake_names(), **kwargs)
    return str(info.value)


# --- schema -------------------------------------------------------------------------------------


def test_minimal_protocol_resolves_defaults():
    protocol = parse_protocol(minimal(), names=fake_names())
    block = protocol.blocks[0]
    assert block.test.time_limit_s == 45.0  # the task's own limit
    assert protocol.practice is not None and protocol.practice.time_limit_s == 30.0
    assert [c.name for c in block.conditions] == ["ms", "learned"]
    assert [c.label for c in block.conditions] == ["Interface A", "Interface B"]
    assert block.conditions[1].config == {"n_modes": 2}  # merged: the map takes n_modes
    assert [d.name for d in protocol.designs()] == ["main"]


def test_labels_run_on_across_blocks_and_can_be_set():
    data = minimal()
    data["blocks"].append({"id": "second", "task": "stack", "test": {"trials": 1},
                           "conditions": [{"map": "ms"}, {"map": "learned", "checkpoint": "l.pt", "label": "Joystick X"}]})
    protocol = parse_protocol(data, names=fake_names())
    assert [[c.label for c in b.conditions] for b in protocol.blocks] == [
        ["Interface A", "Interface B"], ["Interface C", "Joystick X"]
    ]
    data["label_format"] = "Controller {letter}"
    assert parse_protocol(data, names=fake_names()).blocks[1].conditions[0].label == "Controller C"


def test_unknown_key_names_the_valid_ones():
    data = minimal()
    data["blocks"][0]["trails"] = 3
    message = problems(data)
    assert "blocks.0: unknown field(s) 'trails'; valid fields: id, task, robot, title" in message


def test_unknown_top_level_key():
    assert "(top level): unknown field(s) 'colour'" in problems(minimal(colour="red"))


def test_unknown_task_robot_and_map_list_the_known_ones():
    data = minimal(robot="arm9")
    data["blocks"][0]["task"] = "juggle"
    data["blocks"][0]["conditions"][0]["map"] = "telepathy_map_xyz"
    message = problems(data)
    assert "robot: unknown robot 'arm9'; known robots: arm6, arm7" in message
    assert "blocks.0.task: unknown task 'juggle'; known tasks: reach, stack, warmup" in message
    assert "blocks.0.conditions.0.map: unknown action map 'telepathy_map_xyz'; known action maps: learned, ms" in message


@pytest.mark.parametrize("limit", [0, -5, float("inf"), float("nan")])
def test_time_limits_must_be_positive_and_finite(limit):
    data = minimal()
    data["blocks"][0]["test"]["time_limit_s"] = limit
    message = problems(data)
    assert "blocks.0.test.time_limit_s" in message


def test_learned_map_needs_a_checkpoint_and_only_runtime_config():
    data = minimal()
    del data["blocks"][0]["conditions"][1]["checkpoint"]
    assert "action map 'learned' runs on trained weights: set its 'checkpoint'" in problems(data)
    data = minimal()
    data["blocks"][0]["conditions"][1]["config"] = {"speed": 2}
    assert "config field(s) ['speed'] of action map 'learned' are fixed by training" in problems(data)


def test_engineered_map_refuses_a_checkpoint_and_bad_config():
    data = minimal()
    data["blocks"][0]["conditions"][0]["checkpoint"] = "x.pt"
    assert "action map 'ms' takes no checkpoint" in problems(data)
    data = minimal()
    data["blocks"][0]["conditions"][0]["config"] = {"colour": "red"}
    assert "unknown config field(s) ['colour']" in problems(data)


def test_checkpoint_files_are_checked_only_when_asked(tmp_path):
    parse_protocol(minimal(), names=fake_names())  # no checkpoint_dir: not checked
    message = problems(minimal(), checkpoint_dir=tmp_path)
    assert f"checkpoint 'l.pt' not found at {tmp_path / 'l.pt'}" in message
    (tmp_path / "l.pt").write_bytes(b"weights")
    parse_protocol(minimal(), names=fake_names(), checkpoint_dir=tmp_path)


def test_duplicate_conditions_need_names():
    data = minimal()
    data["blocks"][0]["conditions"] = [
        {"map": "learned", "checkpoint": "l.pt", "n_modes": 1},
        {"map": "learned", "checkpoint": "l.pt", "n_modes": 3},
    ]
    assert "condition names must be unique within a block; ['learned'] repeat" in problems(data)
    data["blocks"][0]["conditions"][0]["name"] = "learned_1mode"
    parse_protocol(data, names=fake_names())


def test_practice_must_be_held_out():
    data = minimal(practice={"task": "reach", "map": "ms"})
    assert "practice uses map 'ms' on task 'reach', which a block also uses" in problems(data)


def test_fixed_first_needs_more_conditions_than_it_fixes():
    data = minimal()
    data["blocks"][0]["condition_order"] = {"scheme": "fixed_first", "first": 2}
    assert "condition_order: fixed_first keeps 2 of 2 entries in place" in problems(data)


def test_unknown_scheme_lists_the_schemes():
    data = minimal()
    data["blocks"][0]["condition_order"] = "shuffle"
    message = problems(data)
    assert "blocks.0.condition_order.scheme: Input should be 'fixed', 'williams', 'random_permutations' or 'fixed_first'" in message


def test_unknown_instrument_lists_the_instruments():
    data = minimal()
    data["blocks"][0]["surveys"] = ["likert", "sus"]
    message = problems(data)
    assert "blocks.0.surveys.instruments.1: Input should be 'competence', 'likert', 'likert5', 'nasa_tlx_raw' or 'nasa_tlx_weighted'" in message


def test_duplicate_yaml_keys_are_refused():
    text = yaml.safe_dump(minimal()) + "title: Again\n"
    with pytest.raises(ProtocolError, match="key 'title' appears twice"):
        parse_protocol(text, names=fake_names())


def test_yaml_anchors_and_merges_work():
    text = """
name: merged
title: T
robot: arm7
consent: c
instructions: i
blocks:
  - &base
    id: one
    task: reach
    conditions: [{map: ms}]
    test: {trials: 1}
  - <<: *base
    id: two
    task: stack
"""
    protocol = parse_protocol(text, names=fake_names())
    assert [(b.id, b.task, b.test.time_limit_s) for b in protocol.blocks] == [("one", "reach", 45.0), ("two", "stack", 90.0)]


def test_cohorts_inherit_and_override():
    data = minimal()
    data["cohorts"] = [
        {"name": "a", "site": "north", "target_n": 3},
        {"name": "b", "site": "south", "blocks": [{"id": "solo", "task": "stack", "conditions": [{"map": "ms"}], "test": {"trials": 1}}]},
    ]
    protocol = parse_protocol(data, names=fake_names())
    designs = {d.name: d for d in protocol.designs()}
    assert [b.id for b in designs["a"].blocks] == ["main"]
    assert [b.id for b in designs["b"].blocks] == ["solo"]
    assert designs["a"].practice is not None and designs["a"].target_n == 3
    assert "with cohorts, set target_n on each cohort" in problems({**data, "target_n": 5})


# --- shipped protocols --------------------------------------------------------------------------


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_protocol_validates_against_the_registries(name):
    protocol, source = load_protocol(PROTOCOL_DIR / f"{name}.yaml")
    assert protocol.name == name
    assert source.startswith("#")  # each file documents its thesis reading at the top


def test_scl_vs_pca_cae_follows_section_4_1_1():
    protocol, _ = load_protocol(PROTOCOL_DIR / "scl_vs_pca_cae.yaml")
    assert protocol.target_n == 13 and protocol.block_order.scheme == "fixed"
    assert [b.task for b in protocol.blocks] == ["table_cleaning", "pick_place"]
    for block, limit in zip(protocol.blocks, (60.0, 90.0)):
        assert sorted(c.map for c in block.conditions) == ["cae", "pca", "scl"]
        assert block.condition_order.scheme == "random_permutations"  # randomised per task
        assert (block.training.trials, block.training.time_limit_s) == (1, 300.0)  # five minutes
        assert (block.test.trials, block.test.time_limit_s) == (2, limit)
        assert block.surveys is None
        assert {c.map: c.n_modes for c in block.conditions}["pca"] == 1


def test_scl_vs_ms_pouring_follows_section_4_1_2():
    protocol, _ = load_protocol(PROTOCOL_DIR / "scl_vs_ms_pouring.yaml")
    (block,) = protocol.blocks
    assert protocol.target_n == 14 and block.task == "pouring"
    maps = {c.map: c for c in block.conditions}
    assert sorted(maps) == ["cae", "cartesian_ms", "scl"]
    assert maps["cartesian_ms"].config == {"mode_set": "xy_zyaw_rollpitch"} and maps["cartesian_ms"].n_modes == 3
    assert (block.training.trials, block.training.time_limit_s, block.test.trials, block.test.time_limit_s) == (4, 120, 3, 120)
    assert block.surveys.instruments == ["likert5", "nasa_tlx_weighted"] and block.surveys.when == "after_condition"


@pytest.mark.parametrize("name", ["scl_vs_ms_pouring", "odd_maps_pick_pour_place", "dpc_controllability"])
def test_thesis_protocols_ask_the_weighted_tlx(name):
    """Tables B.11 and B.17 hold multiples of 1/3: weighted scores, not raw means of six ratings."""
    protocol, text = load_protocol(PROTOCOL_DIR / f"{name}.yaml")
    asked = {i for d in protocol.designs() for b in d.blocks if b.surveys for i in b.surveys.instruments}
    assert "nasa_tlx_weighted" in asked and "nasa_tlx_raw" not in asked
    assert "weighted" in text.split("schema_version")[0]


def test_odd_maps_follows_section_4_1_3():
    protocol, _ = load_protocol(PROTOCOL_DIR / "odd_maps_pick_pour_place.yaml")
    (block,) = protocol.blocks
    assert protocol.target_n == 15 and protocol.robot == "panda" and block.task == "pick_pour_place"
    assert [c.map for c in block.conditions] == ["cartesian_ms", "noah", "ae_loss", "scl"]
    assert block.conditions[0].config == {"mode_set": "six_axis"} and block.conditions[0].n_modes == 6
    assert (block.condition_order.scheme, block.condition_order.first) == ("fixed_first", 1)
    assert (block.training.trials, block.training.time_limit_s, block.test.trials, block.test.time_limit_s) == (2, 120, 2, 180)
    assert protocol.reset_allowed(block.allow_reset)
    # Mode switching comes first for everyone; the other three take all 3! orders.
    orders = {tuple(build_plan(protocol, "main", slot, 11).blocks[0].conditions) for slot in range(6)}
    assert len(orders) == 6 and all(order[0] == "cartesian_ms" for order in orders)


def test_dpc_controllability_follows_section_4_2():
    protocol, _ = load_protocol(PROTOCOL_DIR / "dpc_controllability.yaml")
    designs = {d.name: d for d in protocol.designs()}
    kinova = [d for d in designs.values() if d.site == "kinova"]
    franka = [d for d in designs.values() if d.site == "franka"]
    assert sum(d.target_n for d in kinova) == 33 and sum(d.target_n for d in franka) == 19
    baselines = set()
    for design in kinova:
        assert design.practice.task == "practice_blocks" and design.practice.map == "joint_ms"
        assert design.practice.time_limit_s == 180 and design.practice.robot == "gen3_lite"
        barrier, shelf = design.blocks
        assert barrier.task == "barrier" and shelf.task == "shelf"
        assert sorted(c.n_modes for c in barrier.conditions) == [1, 2, 3]
        assert {c.map for c in barrier.conditions} == {"dpc"}
        assert barrier.surveys.instruments == ["competence"]  # B.1: no TLX or Likert for Barrier
        assert shelf.surveys.instruments == ["competence", "likert", "nasa_tlx_weighted"]
        assert (barrier.test.trials, barrier.test.time_limit_s, shelf.test.trials, shelf.test.time_limit_s) == (3, 180, 3, 300)
        (dpc,) = [c for c in shelf.conditions if c.name == "dpc"]
        assert dpc.n_modes == 3
        baselines |= {c.name for c in shelf.conditions if c.name != "dpc"}
    assert baselines == {"dpc_1mode", "cartesian_ms", "pca"}
    for design in franka:
        (pour,) = design.blocks
        assert pour.task == "pick_pour_return" and protocol.robot_of(pour.robot) == "panda"
        assert design.practice.map == "cartesian_ms" and design.practice.task == "practice_blocks"
        assert {c.map for c in pour.conditions} - {"dpc"} <= {"cartesian_ms", "pca"}
    cartesian = [c for d in designs.values() for b in d.blocks for c in b.conditions if c.map == "cartesian_ms"]
    assert all(c.config == {"mode_set": "translation_rotation"} for c in cartesian)


def test_demo_is_small_and_shows_a_learned_map():
    protocol, _ = load_protocol(PROTOCOL_DIR / "demo.yaml")
    plan = build_plan(protocol, "main", 0, protocol.seed)
    trials = [s for s in plan.steps if s.kind == "trial"]
    assert {s.map for s in trials} == {"cartesian_ms", "joint_ms", "scl"}
    assert {s.checkpoint for s in trials if s.map == "scl"} == {"scl_pick_place.pt"}
    assert sum(s.time_limit_s for s in trials) <= 300


# --- CLI ----------------------------------------------------------------------------------------


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_cli_validate_accepts_and_refuses(tmp_path):
    ok = run_cli("protocol", "validate", str(PROTOCOL_DIR / "demo.yaml"))
    assert ok.returncode == 0, ok.stderr
    assert "is a valid protocol 'demo'" in ok.stdout and "6 counterbalancing sequences" in ok.stdout
    assert "analysis: 1 comparison(s): learned_vs_engineered" in ok.stdout
    data = yaml.safe_load((PROTOCOL_DIR / "demo.yaml").read_text())
    data["blocks"][0]["test"]["time_limit_s"] = -1
    data["blocks"][0]["conditions"][1]["map"] = "no_such_map_xyz"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    refused = run_cli("protocol", "validate", str(bad))
    assert refused.returncode == 2
    assert "blocks.0.test.time_limit_s: Input should be greater than 0" in refused.stderr
    assert "blocks.0.conditions.1.map: unknown action map 'no_such_map_xyz'; known action maps:" in refused.stderr
    assert "cartesian_ms" in refused.stderr


def test_cli_check_files_finds_missing_checkpoints(tmp_path):
    result = run_cli("protocol", "validate", str(PROTOCOL_DIR / "scl_vs_ms_pouring.yaml"), "--check-files",
                     "--checkpoint-dir", str(tmp_path))
    assert result.returncode == 2
    assert f"checkpoint 'scl_pouring.pt' not found at {tmp_path / 'scl_pouring.pt'}" in result.stderr


# --- counterbalancing ---------------------------------------------------------------------------


@pytest.mark.parametrize("n", range(1, 9))
def test_williams_square_is_latin_and_carryover_balanced(n):
    rows = williams_square(n)
    assert len(rows) == (n if n % 2 == 0 or n == 1 else 2 * n)
    assert all(sorted(row) == list(range(n)) for row in rows)
    for position in range(n):  # every condition equally often in every position
        counts = collections.Counter(row[position] for row in rows)
        assert len(set(counts.values())) == 1 and len(counts) == n
    if n > 1:  # every ordered pair of distinct conditions follows each other equally often
        pairs = collections.Counter((row[i], row[i + 1]) for row in rows for i in range(n - 1))
        assert len(pairs) == n * (n - 1) and len(set(pairs.values())) == 1


def test_williams_rows_for_four():
    assert williams_square(4)[0] == (0, 1, 3, 2)


def test_factor_orders_schemes():
    rng = derived_rng(5, "x")
    assert factor_orders(Counterbalance(scheme="fixed"), 3, rng) == [(0, 1, 2)]
    perms = factor_orders(Counterbalance(scheme="random_permutations"), 3, derived_rng(5, "x"))
    assert sorted(perms) == sorted(itertools.permutations(range(3)))
    assert perms == factor_orders(Counterbalance(scheme="random_permutations"), 3, derived_rng(5, "x"))
    assert perms != factor_orders(Counterbalance(scheme="random_permutations"), 3, derived_rng(6, "x"))
    first = factor_orders(Counterbalance(scheme="fixed_first", first=1), 4, derived_rng(1))
    assert len(first) == 6 and all(row[0] == 0 and sorted(row) == [0, 1, 2, 3] for row in first)


@settings(max_examples=60, deadline=None)
@given(sizes=st.lists(st.integers(1, 6), min_size=1, max_size=3), extra=st.integers(0, 40))
def test_every_factor_and_sequence_stays_balanced(sizes, extra):
    total = math.prod(sizes)
    seen = set()
    counts = [collections.Counter() for _ in sizes]
    for slot in range(total + extra):
        rows = rows_for_sequence(slot % total, sizes)
        if slot < total:
            seen.add(tuple(rows))
        for factor, row in enumerate(rows):
            counts[factor][row] += 1
            values = [counts[factor][r] for r in range(sizes[factor])]
            assert max(values) - min(values) <= 1, (sizes, slot, factor, values)
    assert len(seen) == total  # one cycle visits every combination once


# --- plans --------------------------------------------------------------------------------------


def test_plans_are_reproducible_and_neutral():
    protocol = parse_protocol(minimal(), names=fake_names())
    plan = build_plan(protocol, "main", 3, 99)
    assert plan == build_plan(protocol, "main", 3, 99)
    keys = [s.key for s in plan.steps]
    assert keys[:3] == ["consent", "instructions", "practice.1"]
    assert all("learned" not in k and "ms" not in k for k in keys)
    assert keys[3:] == ["b1.c1.test.1", "b1.c1.test.2", "b1.c2.test.1", "b1.c2.test.2"]
    orders = collections.Counter(tuple(build_plan(protocol, "main", s, 99).blocks[1].conditions) for s in range(10))
    assert orders == {("ms", "learned"): 5, ("learned", "ms"): 5}


def test_trial_numbers_run_through_training_and_test():
    data = minimal()
    data["blocks"][0]["training"] = {"trials": 2, "time_limit_s": 10}
    data["blocks"][0]["surveys"] = {"instruments": ["likert", "competence", "nasa_tlx_raw"], "order": "random"}
    protocol = parse_protocol(data, names=fake_names())
    plan = build_plan(protocol, "main", 0, 1)
    trials = [s for s in plan.steps if s.kind == "trial" and s.block_position == 1][:4]
    assert [(s.phase, s.trial_index, s.trial_number, s.time_limit_s) for s in trials] == [
        ("training", 1, 1, 10.0), ("training", 2, 2, 10.0), ("test", 1, 3, 45.0), ("test", 2, 4, 45.0)
    ]
    surveys = [[s.instrument for s in build_plan(protocol, "main", slot, 1).steps if s.kind == "survey"][:3] for slot in range(8)]
    assert all(sorted(order) == ["competence", "likert", "nasa_tlx_raw"] for order in surveys)
    assert len({tuple(order) for order in surveys}) > 1  # shuffled per participant
    assert surveys == [[s.instrument for s in build_plan(protocol, "main", slot, 1).steps if s.kind == "survey"][:3] for slot in range(8)]


def test_sequence_count_multiplies_the_factors():
    protocol, _ = load_protocol(PROTOCOL_DIR / "scl_vs_pca_cae.yaml")
    assert cohort_sequence_count(protocol, "main", 0) == 36


# --- cohort allocation --------------------------------------------------------------------------


def test_least_completed_cohort_wins_then_least_allocated():
    data = minimal()
    data["cohorts"] = [{"name": "a", "site": "north"}, {"name": "b", "site": "north"}, {"name": "c", "site": "south"}]
    protocol = parse_protocol(data, names=fake_names())
    assert choose_cohort(protocol, {}) == "a"
    counts = {"a": CohortCount(completed=2, allocated=2), "b": CohortCount(completed=1, allocated=5)}
    assert choose_cohort(protocol, counts, site="north") == "b"  # fewer completed, despite more allocated
    counts = {"a": CohortCount(completed=1, allocated=3), "b": CohortCount(completed=1, allocated=2)}
    assert choose_cohort(protocol, counts, site="north") == "b"
    assert choose_cohort(protocol, counts, site="south") == "c"
    with pytest.raises(Exception, match="unknown site 'east'; known sites: north, south"):
        choose_cohort(protocol, counts, site="east")


# --- instruments --------------------------------------------------------------------------------


def test_instrument_item_names():
    assert get_instrument("competence").item_names == ["user_confidence", "task_completion", "robot_navigation", "user_autonomy"]
    assert len(get_instrument("likert").item_names) == 10
    assert get_instrument("likert5").item_names == ["intuitive", "precise", "smoothness", "undo", "control"]
    weighted = get_instrument("nasa_tlx_weighted").item_names
    assert weighted[:6] == ["mental", "physical", "temporal", "performance", "effort", "frustration"]
    assert len(weighted) == 21 and weighted[6] == "pair:mental|physical" and weighted[-1] == "pair:effort|frustration"
    assert {get_instrument(name).export_name for name in INSTRUMENTS} == {"competence", "likert", "likert5", "nasa_tlx"}


def test_item_names_match_the_analysis():
    scoring = pytest.importorskip("analysis.scoring")
    assert tuple(get_instrument("competence").item_names) == scoring.COMPETENCE_ITEMS
    assert tuple(get_instrument("likert").item_names) == scoring.LIKERT_ITEMS
    assert tuple(get_instrument("likert5").item_names) == scoring.LIKERT5_ITEMS
    assert tuple(get_instrument("nasa_tlx_raw").item_names) == scoring.NASA_TLX_SUBSCALES
    assert get_instrument("nasa_tlx_weighted").item_names[6] == scoring.nasa_tlx_pair_item("mental", "physical")


def test_answers_are_validated():
    tlx = get_instrument("nasa_tlx_raw")
    good = {name: 50 for name in tlx.item_names}
    assert tlx.validate_answers(good)["mental"] == 50.0
    with pytest.raises(SurveyAnswerError, match=r"missing answer\(s\) for \['frustration'\]"):
        tlx.validate_answers({k: v for k, v in good.items() if k != "frustration"})
    with pytest.raises(SurveyAnswerError, match="must be one of 0..100 in steps of 5, got 52"):
        tlx.validate_answers({**good, "effort": 52})
    with pytest.raises(SurveyAnswerError, match=r"unknown item\(s\) \['boredom'\]"):
        tlx.validate_answers({**good, "boredom": 5})
    likert = get_instrument("likert5")
    with pytest.raises(SurveyAnswerError, match="must be one of 1..7"):
        likert.validate_answers({name: 0 for name in likert.item_names})
    weighted = get_instrument("nasa_tlx_weighted")
    answers = {name: (0 if name.startswith("pair:") else 5) for name in weighted.item_names}
    answers["pair:mental|physical"] = 2
    with pytest.raises(SurveyAnswerError, match="must be 0 \\(first subscale chosen\\) or 1"):
        weighted.validate_answers(answers)


@pytest.mark.parametrize("checkpoint", ["/etc/passwd", "../secret.pt", "maps/../../x.pt", "~/x.pt", "..\\x.pt"])
def test_a_checkpoint_outside_the_checkpoint_dir_is_refused_without_probing_it(checkpoint, tmp_path):
    """A protocol can name no file outside the checkpoint directory, and learns nothing about one."""
    data = minimal()
    data["blocks"][0]["conditions"][1]["checkpoint"] = checkpoint
    for checkpoint_dir in (None, tmp_path):
        message = problems(data, checkpoint_dir=checkpoint_dir)
        assert f"checkpoint {checkpoint!r} must be a relative path inside the checkpoint directory" in message
        assert "not found" not in message


def test_a_checkpoint_linked_out_of_the_checkpoint_dir_is_refused(tmp_path):
    from server.protocols import resolve_checkpoint

    outside = tmp_path / "outside.pt"
    outside.write_bytes(b"x")
    inside = tmp_path / "maps"
    inside.mkdir()
    (inside / "link.pt").symlink_to(outside)
    (inside / "real.pt").write_bytes(b"x")
    assert resolve_checkpoint("real.pt", inside) == (inside / "real.pt").resolve()
    with pytest.raises(ValueError, match="resolves outside the checkpoint directory"):
        resolve_checkpoint("link.pt", inside)
