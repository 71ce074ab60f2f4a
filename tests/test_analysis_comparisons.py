"""Comparisons declared in a protocol's ``analysis:`` block: validation, pooling, tests, reproduction."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scikit_posthocs
import yaml
from scipy import stats

from analysis.comparisons import POOLED, pooled_observations, run_comparison
from analysis.dataset import load_export, observations
from analysis.design import AnalysisPlan, Comparison
from analysis.reproduction import evaluate_findings, findings_for, load_findings, max_drift
from analysis.stats import StatSettings
from analysis.synthetic import write_protocol_export
from server.protocols import ProtocolError, load_protocol, parse_protocol

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = ROOT / "study_protocols"
THESIS_PROTOCOLS = ("scl_vs_pca_cae", "scl_vs_ms_pouring", "odd_maps_pick_pour_place", "dpc_controllability")


def _with_comparison(**changes) -> str:
    """The dpc_controllability protocol text with its first comparison changed."""
    data = yaml.safe_load((PROTOCOLS / "dpc_controllability.yaml").read_text(encoding="utf-8"))
    data["analysis"]["comparisons"][0].update(changes)
    return yaml.safe_dump(data, sort_keys=False)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"groups": {"one_mode": ["dpc_1mode"], "three_modes": ["dpc_3modes"]}}, "condition(s) 'dpc_3modes' do not run in the included tasks"),
        ({"include": [{"task": "barier"}]}, "no block runs task 'barier'"),
        ({"include": [{"task": "shelf", "cohorts": ["kinova_dpc_vs_2mode"]}]}, "unknown cohort 'kinova_dpc_vs_2mode'"),
        ({"include": [{"task": "barrier", "cohorts": ["franka_dpc_vs_pca"]}]}, "cohort 'franka_dpc_vs_pca' does not run task 'barrier'"),
        ({"metrics": ["success", "likert.control"], "include": [{"task": "barrier"}]}, "metric(s) of likert are not surveyed in the included tasks"),
        ({"metrics": ["competence.confidence"]}, "competence has no item 'confidence'"),
        ({"metrics": ["sucess"]}, "unknown metric(s) 'sucess'"),
        ({"tests": ["wilcoxon"]}, "test(s) wilcoxon need unit: participant"),
        ({"groups": {"one_mode": ["dpc_1mode"]}}, "at least two groups"),
        ({"groups": {"a": ["dpc"], "b": ["dpc"]}}, "condition 'dpc' is in groups 'a' and 'b'"),
    ],
)
def test_a_comparison_that_names_what_the_protocol_lacks_is_refused_by_name(changes, message):
    with pytest.raises(ProtocolError) as caught:
        parse_protocol(_with_comparison(**changes), source="dpc.yaml")
    assert "q1_modes" in str(caught.value) or "analysis" in str(caught.value)
    assert message in str(caught.value)


def test_every_thesis_protocol_declares_comparisons_and_has_findings():
    findings = load_findings()
    for name in THESIS_PROTOCOLS:
        protocol, _ = load_protocol(PROTOCOLS / f"{name}.yaml")
        assert protocol.analysis is not None and protocol.analysis.comparisons, name
        declared = {c.name for c in protocol.analysis.comparisons}
        held = findings_for(name)
        assert held, f"no thesis finding is held against {name}"
        for finding in held:
            assert finding.comparison is None or finding.comparison in declared, finding.id
    assert {f.section for f in findings} >= {"§4.1.1", "§4.1.2", "§4.1.3", "§4.2.2", "§4.2.3", "§4.2.4"}


def _obs(rows):
    return pd.DataFrame(rows, columns=["kind", "task", "cohort", "metric", "condition", "participant", "trial", "value"])


# Hand-made data: two tasks (cohort "a" does both, cohort "b" only t2), conditions x, y and z.
HAND = _obs([
    ("trial", "t1", "a", "success", "x", "P1", "1", 1.0), ("trial", "t1", "a", "success", "y", "P1", "1", 0.0),
    ("trial", "t1", "a", "success", "x", "P2", "1", 1.0), ("trial", "t1", "a", "success", "y", "P2", "1", 1.0),
    ("trial", "t2", "a", "success", "x", "P1", "1", 0.0), ("trial", "t2", "a", "success", "z", "P1", "1", 0.0),
    ("trial", "t2", "b", "success", "x", "P3", "1", 1.0), ("trial", "t2", "b", "success", "z", "P3", "1", 0.0),
    ("trial", "t2", "b", "success", "x", "P3", "2", 1.0), ("trial", "t2", "b", "success", "z", "P3", "2", 1.0),
    ("trial", "t1", "a", "duration_s", "x", "P1", "1", 10.0), ("trial", "t1", "a", "duration_s", "y", "P1", "1", 31.0),
    ("trial", "t1", "a", "duration_s", "x", "P2", "1", 12.0), ("trial", "t1", "a", "duration_s", "y", "P2", "1", 25.0),
    ("trial", "t2", "a", "duration_s", "x", "P1", "1", 14.0), ("trial", "t2", "a", "duration_s", "z", "P1", "1", 40.0),
    ("trial", "t2", "b", "duration_s", "x", "P3", "1", 9.0), ("trial", "t2", "b", "duration_s", "z", "P3", "1", 22.0),
    ("trial", "t2", "b", "duration_s", "x", "P3", "2", 30.0), ("trial", "t2", "b", "duration_s", "z", "P3", "2", 35.0),
])


def _comparison(**values) -> Comparison:
    base = {"name": "c", "title": "C", "include": [{"task": "t1"}, {"task": "t2"}], "groups": {"first": ["x"], "other": ["y", "z"]},
            "metrics": ["success", "duration_s"]}
    return Comparison.model_validate(base | values)


def test_pooling_relabels_conditions_into_groups_across_tasks_and_cohorts():
    pooled = pooled_observations(HAND, _comparison(include=[{"task": "t1"}, {"task": "t2", "cohorts": ["b"]}]))
    assert set(pooled["task"]) == {"c"} and set(pooled["cohort"]) == {POOLED}
    # t2 of cohort a is left out: 4 (t1) + 4 (t2, cohort b) observations per metric
    assert pooled.groupby("metric").size().to_dict() == {"duration_s": 8, "success": 8}
    assert sorted(pooled["condition"].unique()) == ["first", "other"]
    assert set(pooled.loc[pooled["condition"] == "other", "source_condition"]) == {"y", "z"}


def test_per_trial_pooled_tests_match_scipy():
    result = run_comparison(HAND, _comparison(tests=["mann_whitney", "brunner_munzel", "kruskal_dunn"]), StatSettings(adjust="none", permutation_below=0))
    durations = HAND[HAND["metric"] == "duration_s"]
    first = durations.loc[durations["condition"] == "x", "value"].to_numpy()
    other = durations.loc[durations["condition"].isin(["y", "z"]), "value"].to_numpy()
    rows = result.tests[result.tests["metric"] == "duration_s"].set_index("test")
    expected = stats.mannwhitneyu(first, other, alternative="two-sided", method="exact")
    assert rows.loc["mann_whitney", "p_value"] == pytest.approx(expected.pvalue)
    assert rows.loc["mann_whitney", "statistic"] == pytest.approx(expected.statistic)
    assert rows.loc["brunner_munzel", "p_value"] == pytest.approx(stats.brunnermunzel(first, other).pvalue)
    assert rows.loc["kruskal", "p_value"] == pytest.approx(stats.kruskal(first, other).pvalue)
    dunn = scikit_posthocs.posthoc_dunn([first, other])
    assert rows.loc["dunn", "p_value"] == pytest.approx(float(dunn.iloc[0, 1]))
    assert set(rows["observations"]) == {10} and set(rows["participants"]) == {3} and set(rows["design"]) == {"pooled"}
    assert "mood_median" not in rows.index and "welch_t" not in rows.index  # only the tests named
    summary = result.summary[result.summary["metric"] == "duration_s"].set_index("group")
    assert summary.loc["first", "count"] == 5 and summary.loc["other", "count"] == 5
    assert summary.loc["first", "mean"] == pytest.approx(first.mean())
    assert summary.loc["first", "participants"] == 3


def test_per_participant_pooled_tests_are_paired_when_every_participant_has_every_group():
    result = run_comparison(HAND, _comparison(unit="participant"), StatSettings(adjust="none"))
    durations = HAND[HAND["metric"] == "duration_s"]
    means = durations.assign(group=np.where(durations["condition"] == "x", "first", "other")).groupby(["participant", "group"])["value"].mean().unstack()
    row = result.tests[(result.tests["metric"] == "duration_s")].iloc[0]
    assert (row["test"], row["design"], row["participants"]) == ("wilcoxon", "within", 3)
    assert row["p_value"] == pytest.approx(stats.wilcoxon(means["first"], means["other"]).pvalue)
    assert row["statistic"] == pytest.approx(stats.wilcoxon(means["first"], means["other"]).statistic)


def test_per_participant_friedman_matches_scipy_with_three_groups():
    comparison = _comparison(unit="participant", groups={"gx": ["x"], "gy": ["y"], "gz": ["z"]}, metrics=["duration_s"])
    values = {"P1": (10, 30, 21), "P2": (12, 25, 33), "P3": (9, 22, 18), "P4": (15, 14, 40)}
    rows = [("trial", task, "a", "duration_s", condition, participant, "1", value + offset)
            for participant, triple in values.items() for condition, value in zip("xyz", triple)
            for task, offset in (("t1", 0.0), ("t2", 2.0))]  # each participant's mean = value + 1
    paired = _obs(rows)
    result = run_comparison(paired, comparison, StatSettings(adjust="none"))
    table = pd.DataFrame(values, index=["x", "y", "z"]).T + 1.0
    row = result.tests.iloc[0]
    assert (row["test"], row["design"], row["participants"]) == ("friedman", "within", 4)
    assert row["p_value"] == pytest.approx(stats.friedmanchisquare(table["x"], table["y"], table["z"]).pvalue)
    conover = scikit_posthocs.posthoc_conover_friedman(table.to_numpy())
    post_hoc = result.tests[result.tests["test"] == "conover_friedman"].set_index(["group_a", "group_b"])
    assert post_hoc.loc[("gx", "gz"), "p_value"] == pytest.approx(float(conover.iloc[0, 2]))
    # P4 never uses z: between-subject, so Kruskal-Wallis and Dunn on the participant means
    between = run_comparison(paired[~((paired["participant"] == "P4") & (paired["condition"] == "z"))], comparison, StatSettings(adjust="none"))
    assert set(between.tests["design"]) == {"between"}
    assert list(between.tests["test"]) == ["kruskal", "dunn", "dunn", "dunn"]
    expected = stats.kruskal(table["x"], table["y"], table["z"].drop("P4"))
    assert between.tests.iloc[0]["p_value"] == pytest.approx(expected.pvalue)


def test_a_group_without_data_is_noted_not_tested():
    result = run_comparison(HAND, _comparison(include=[{"task": "t1"}], groups={"first": ["x"], "other": ["z"]}))
    assert result.tests.empty
    assert any("no values for group(s) other" in note for note in result.notes)


@pytest.fixture(scope="module")
def thesis_exports(tmp_path_factory):
    root = tmp_path_factory.mktemp("thesis")
    exports = {}
    for name in THESIS_PROTOCOLS:
        protocol, _ = load_protocol(PROTOCOLS / f"{name}.yaml")
        exports[name] = (protocol, load_export(write_protocol_export(protocol, root / name, seed=3)))
    return exports


def test_a_synthetic_export_of_each_thesis_protocol_yields_every_declared_comparison(thesis_exports):
    for name, (protocol, export) in thesis_exports.items():
        assert export.plan == protocol.analysis, f"{name}: the export carries the plan"
        obs = observations(export)
        for comparison in protocol.analysis.comparisons:
            result = run_comparison(obs, comparison, StatSettings(adjust="none"))
            assert not result.tests.empty, (name, comparison.name, result.notes)
            assert set(result.summary["group"]) == set(comparison.groups), (name, comparison.name)


def test_the_dpc_comparisons_pool_the_cohorts_the_thesis_pooled(thesis_exports):
    protocol, export = thesis_exports["dpc_controllability"]
    obs = observations(export)
    plan = {c.name: c for c in protocol.analysis.comparisons}

    def sizes(name: str, metric: str) -> dict[str, tuple[int, int]]:
        summary = run_comparison(obs, plan[name], StatSettings()).summary
        rows = summary[summary["metric"] == metric]
        return {g: (int(c), int(p)) for g, c, p in zip(rows["group"], rows["count"], rows["participants"])}

    # Barrier: one comparison over all three Kinova cohorts (33 participants, 3 trials each)
    assert sizes("barrier_modes", "success") == {"dpc_1mode": (99, 33), "dpc_2mode": (99, 33), "dpc_3mode": (99, 33)}
    # Q1: Barrier (33) and the 1-mode Shelf cohort (11): 3 trials each
    assert sizes("q1_modes", "success") == {"one_mode": (99 + 33, 33), "three_modes": (99 + 33, 33)}
    # Q2: the PCA cohorts of Shelf (11) and Pour (10); Q3: the Cartesian cohorts (11 and 9)
    assert sizes("q2_state", "success") == {"dpc": (63, 21), "pca": (63, 21)}
    assert sizes("q3_learned_vs_engineered", "success") == {"dpc": (60, 20), "cartesian_ms": (60, 20)}
    assert sizes("q2_state", "competence.score") == {"dpc": (21, 21), "pca": (21, 21)}


def test_analyze_writes_the_comparisons_and_the_findings_evaluate(tmp_path, thesis_exports):
    from analysis.options import make_options
    from analysis.pipeline import run_analysis

    protocol, export = thesis_exports["scl_vs_ms_pouring"]
    result = run_analysis(export.directory, tmp_path / "out", make_options(conventions="thesis", figures=False))
    tests = pd.read_csv(result.out / "comparisons.csv")
    assert set(tests["comparison"]) == {"pouring_interfaces"}
    assert {"kruskal", "dunn"} == set(tests["test"])
    assert (result.out / "tables" / "cmp__pouring_interfaces.md").exists()
    report = (result.out / "report.md").read_text(encoding="utf-8")
    assert "## Comparisons declared in the protocol" in report and "Pouring, SCL against CAE and mode switching" in report
    findings = evaluate_findings(findings_for("scl_vs_ms_pouring"), result.out)
    by_id = {f["id"]: f for f in findings}
    kruskal = tests[(tests["metric"] == "success") & (tests["test"] == "kruskal")]["p_value"].iloc[0]
    assert by_id["s412_kruskal"]["agree"] is bool(kruskal < 0.05)
    assert by_id["s412_ms_switches"]["agree"] is None and "ms: mean" in by_id["s412_ms_switches"]["checks"][0]["simulated"]


def test_the_shipped_cae_maps_drift_at_zero_input_and_scl_does_not():
    assert max_drift("cae_pick_place.pt") > 0.1
    assert max_drift("scl_pick_place.pt") == 0.0


def test_an_old_export_without_analysis_json_reads_the_protocol_file(tmp_path, thesis_exports):
    protocol, export = thesis_exports["scl_vs_ms_pouring"]
    old = tmp_path / "old"
    old.mkdir()
    for name in ("trials.csv", "surveys.csv"):
        (old / name).write_bytes((export.directory / name).read_bytes())
    (old / "protocol_v1.yaml").write_text("name: first\n", encoding="utf-8")
    (old / "protocol_v2.yaml").write_text((PROTOCOLS / "scl_vs_ms_pouring.yaml").read_text(encoding="utf-8"), encoding="utf-8")
    loaded = load_export(old)
    assert loaded.plan == protocol.analysis and loaded.plan_source == "protocol_v2.yaml"
    (old / "analysis.json").write_text(json.dumps({"comparisons": [{"name": "x"}]}), encoding="utf-8")
    with pytest.raises(Exception, match="analysis.json is invalid: comparisons.0.title: Field required"):
        load_export(old)


def test_the_plan_round_trips_through_json():
    protocol, _ = load_protocol(PROTOCOLS / "dpc_controllability.yaml")
    dumped = protocol.analysis.model_dump(mode="json", exclude_none=True)
    assert AnalysisPlan.model_validate(json.loads(json.dumps(dumped))) == protocol.analysis


def test_analyze_plan_runs_a_protocols_comparisons_on_an_export_without_them(tmp_path, capsys):
    from analysis.synthetic import write_synthetic_export
    from server.cli import main

    export = write_synthetic_export(tmp_path / "export", tasks=("pick_place",), conditions=("cartesian_ms", "joint_ms", "scl"),
                                    n_participants=4, with_ticks=False)
    assert not (export / "analysis.json").exists()
    code = main(["analyze", str(export), "--out", str(tmp_path / "out"), "--no-figures", "--plan", str(PROTOCOLS / "demo.yaml")])
    assert code == 0
    tests = pd.read_csv(tmp_path / "out" / "comparisons.csv")
    assert set(tests["comparison"]) == {"learned_vs_engineered"}
    summary = pd.read_csv(tmp_path / "out" / "comparisons_summary.csv")
    success = summary[summary["metric"] == "success"].set_index("group")
    assert success.loc["engineered", "count"] == 2 * success.loc["learned", "count"]  # two conditions pooled
    plain = tmp_path / "plain.yaml"
    plain.write_text("name: x\n", encoding="utf-8")
    assert main(["analyze", str(export), "--out", str(tmp_path / "out2"), "--plan", str(plain)]) == 2
    assert f"{plain} declares no comparisons (no analysis: block)" in capsys.readouterr().err
