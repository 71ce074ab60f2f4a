"""Per-participant tests (analysis.participants) against scipy and scikit-posthocs on small data."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scikit_posthocs
from scipy import stats

from analysis.participants import compare_participants, participant_values
from analysis.stats import StatSettings


def trials(rows: list[tuple[str, str, float]], *, metric: str = "success", task: str = "shelf") -> pd.DataFrame:
    """(participant, condition, value) per trial, as analysis.dataset.observations gives them."""
    frame = pd.DataFrame(rows, columns=["participant", "condition", "value"])
    frame["kind"], frame["task"], frame["cohort"], frame["metric"] = "trial", task, "main", metric
    frame["trial"] = frame.groupby(["participant", "condition"]).cumcount() + 1
    return frame


def test_a_participant_value_is_the_mean_of_their_trials():
    obs = trials([("P1", "a", 1), ("P1", "a", 0), ("P1", "a", 1), ("P1", "b", 0), ("P1", "b", np.nan), ("P2", "a", 0)])
    values = participant_values(obs).set_index(["participant", "condition"])["value"]
    assert values.to_dict() == {("P1", "a"): pytest.approx(2 / 3), ("P1", "b"): 0.0, ("P2", "a"): 0.0}


def test_within_subject_two_conditions_is_wilcoxon_on_the_participant_rates():
    # Three trials each; success counts a: 3 2 3 3 1 2 2, b: 1 0 2 1 0 1 0.
    counts = {"a": [3, 2, 3, 3, 1, 2, 2], "b": [1, 0, 2, 1, 0, 1, 0]}
    rows = [(f"P{i}", c, float(k < counts[c][i])) for c in counts for i in range(7) for k in range(3)]
    result = compare_participants(trials(rows))
    (row,) = result.itertuples()
    assert (row.test, row.design, row.unit, row.participants) == ("wilcoxon", "within", "participant", 7)
    expected = stats.wilcoxon(np.array(counts["a"]) / 3, np.array(counts["b"]) / 3)
    assert row.p_value == pytest.approx(expected.pvalue) and row.statistic == pytest.approx(expected.statistic)
    assert row.p_adjusted == row.p_value


def test_within_subject_three_conditions_is_friedman_then_conover():
    rng = np.random.default_rng(4)
    table = pd.DataFrame({"dpc": rng.normal(30, 5, 8), "dpc_1mode": rng.normal(40, 5, 8), "pca": rng.normal(55, 5, 8)},
                         index=[f"P{i}" for i in range(8)])
    rows = [(p, c, float(table.loc[p, c])) for p in table.index for c in table.columns]
    result = compare_participants(trials(rows, metric="duration_s"), StatSettings(adjust="holm"))
    omnibus = result[result["test"] == "friedman"].iloc[0]
    assert omnibus["p_value"] == pytest.approx(stats.friedmanchisquare(*(table[c] for c in table.columns)).pvalue)
    post = result[result["test"] == "conover_friedman"].set_index(["group_a", "group_b"])
    raw = scikit_posthocs.posthoc_conover_friedman(table.to_numpy())
    adjusted = scikit_posthocs.posthoc_conover_friedman(table.to_numpy(), p_adjust="holm")
    assert post.loc[("dpc", "pca"), "p_value"] == pytest.approx(raw.iloc[0, 2])
    assert post.loc[("dpc", "pca"), "p_adjusted"] == pytest.approx(adjusted.iloc[0, 2])
    assert set(result["design"]) == {"within"} and set(result["participants"]) == {8}


def test_between_subject_cohorts_are_tested_unpaired():
    # Shelf cohorts: each participant used DPC and one baseline; pooled, nobody has all three.
    rows = [(f"P{i}", "dpc", float(i % 2)) for i in range(9)]
    rows += [(f"P{i}", "pca", 0.0) for i in range(3)] + [(f"P{i}", "cartesian_ms", 1.0) for i in range(3, 6)]
    rows += [(f"P{i}", "dpc_1mode", float(i % 3 == 0)) for i in range(6, 9)]
    result = compare_participants(trials(rows))
    assert set(result["design"]) == {"between"} and result.iloc[0]["test"] == "kruskal"
    # DPC against PCA: three people used both, six DPC only, so the comparison is unpaired.
    (two,) = compare_participants(trials([r for r in rows if r[1] in ("dpc", "pca")])).itertuples()
    assert (two.test, two.design, two.participants) == ("mann_whitney", "between", 9)


def test_two_cohorts_of_different_people_get_mann_whitney():
    rows = [(f"A{i}", "dpc", v) for i, v in enumerate([1, 1, 0.5, 1, 0.5])]
    rows += [(f"B{i}", "pca", v) for i, v in enumerate([0, 0.5, 0, 0, 0.5, 0])]
    (row,) = compare_participants(trials(rows)).itertuples()
    assert (row.test, row.design, row.participants) == ("mann_whitney", "between", 11)
    assert row.p_value == pytest.approx(stats.mannwhitneyu([1, 1, 0.5, 1, 0.5], [0, 0.5, 0, 0, 0.5, 0]).pvalue, rel=1e-6)


def test_analyze_writes_the_per_participant_tests(tmp_path):
    from analysis.synthetic import write_synthetic_export
    from server.cli import main

    export = write_synthetic_export(tmp_path / "export", seed=3, n_participants=6, tasks=("shelf",),
                                    conditions=("dpc", "pca"), trials_per_condition=3, mean_duration_s=20.0)
    out = tmp_path / "out"
    assert main(["analyze", str(export), "--out", str(out), "--no-figures"]) == 0
    tests = pd.read_csv(out / "tests_per_participant.csv")
    success = tests[tests["metric"] == "success"].iloc[0]
    assert (success["unit"], success["design"], success["test"], success["participants"]) == ("participant", "within", "wilcoxon", 6)
    assert "## Per-participant tests" in (out / "report.md").read_text()
