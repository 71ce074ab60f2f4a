"""End to end: a synthetic export directory through `teleop-study analyze` to the report."""

from __future__ import annotations

import itertools
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as scipy_stats

from analysis.scoring import NASA_TLX_SUBSCALES
from analysis.synthetic import write_synthetic_export
from server.cli import main

CONDITIONS = ("dpc", "cartesian_ms", "pca")  # displayed in natural order: cartesian_ms, dpc, pca
TASKS = ("shelf", "pour")


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory) -> Path:
    return write_synthetic_export(
        tmp_path_factory.mktemp("export"), seed=7, n_participants=5, tasks=TASKS, conditions=CONDITIONS,
        trials_per_condition=2, mean_duration_s=12.0,
    )


@pytest.fixture(scope="module")
def analysed(export_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("analysis")
    assert main(["analyze", str(export_dir), "--out", str(out)]) == 0
    return out


def _non_practice(export_dir: Path) -> pd.DataFrame:
    trials = pd.read_csv(export_dir / "trials.csv")
    return trials[~trials["practice"]]


def test_every_output_is_written(analysed):
    for name in ("summary.csv", "tests.csv", "report.md"):
        assert (analysed / name).stat().st_size > 0
    for task in TASKS:
        for shape in ("b3", "b4"):
            for suffix in (".md", ".tex"):
                assert (analysed / "tables" / f"{shape}__{task}__main{suffix}").exists()
        kinds = ["violins", "radar_likert", "bars_ci99"] + (["outcomes"] if task == "pour" else [])
        for kind in kinds:
            png = analysed / "figures" / f"{task}__main__{kind}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
            assert (analysed / "figures" / f"{task}__main__{kind}.svg").read_text().lstrip().startswith("<?xml")
    assert not (analysed / "figures" / "shelf__main__outcomes.png").exists()  # no subtask outcomes on shelf


def test_summary_numbers_match_the_export(analysed, export_dir):
    summary = pd.read_csv(analysed / "summary.csv")
    assert list(summary.columns) == ["task", "cohort", "metric", "group", "mean", "median", "std", "min", "max", "q1", "q3", "count"]
    trials = _non_practice(export_dir)
    row = lambda task, metric, group: summary[(summary["task"] == task) & (summary["metric"] == metric) & (summary["group"] == group)].iloc[0]
    durations = trials.loc[(trials["task"] == "shelf") & (trials["condition"] == "dpc"), "duration_s"]
    duration = row("shelf", "duration_s", "dpc")
    assert duration["count"] == 10
    assert duration["mean"] == pytest.approx(durations.mean())
    assert duration["std"] == pytest.approx(durations.std(ddof=1))
    assert (duration["q1"], duration["q3"]) == pytest.approx(tuple(np.percentile(durations, [25, 75])))
    success = trials.loc[(trials["task"] == "pour") & (trials["condition"] == "pca"), "success"].astype(float)
    p = success.mean()
    assert row("pour", "success", "pca")["std"] == pytest.approx(math.sqrt(p * (1 - p)))  # Bernoulli
    resets = trials.loc[(trials["task"] == "pour") & (trials["condition"] == "dpc")]
    assert row("pour", "resets_total", "dpc")["mean"] == pytest.approx((resets["resets_voluntary"] + resets["resets_involuntary"]).mean())
    # pour has subtask outcomes; their shares sum to one
    shares = sum(row("pour", f"outcome.{o}", "dpc")["mean"] for o in ("complete", "just_missed_pour", "partial", "failed"))
    assert shares == pytest.approx(1.0)
    assert not (summary["task"] == "practice").any()  # practice trials are excluded


def test_survey_composites_match_a_hand_computation(analysed, export_dir):
    surveys = pd.read_csv(export_dir / "surveys.csv")
    mine = surveys[(surveys["participant"] == "P03") & (surveys["task"] == "pour") & (surveys["condition"] == "cartesian_ms")]
    scores = dict(zip(mine["item"], mine["score"]))
    weights = dict.fromkeys(NASA_TLX_SUBSCALES, 0)
    for a, b in itertools.combinations(NASA_TLX_SUBSCALES, 2):
        weights[b if scores[f"pair:{a}|{b}"] == 1 else a] += 1
    weighted = sum(weights[s] * scores[s] for s in NASA_TLX_SUBSCALES) / 15
    competence = np.mean([scores[i] for i in ("user_confidence", "task_completion", "robot_navigation", "user_autonomy")])

    summary = pd.read_csv(analysed / "summary.csv")
    pour = summary[(summary["task"] == "pour") & (summary["group"] == "cartesian_ms")].set_index("metric")
    assert pour.loc["competence.score", "count"] == 5 and pour.loc["nasa_tlx.weighted", "count"] == 5
    # one value per participant: the summary's max/min bracket this participant's composites
    assert pour.loc["nasa_tlx.weighted", "min"] <= weighted <= pour.loc["nasa_tlx.weighted", "max"]
    per_participant = surveys[(surveys["task"] == "pour") & (surveys["condition"] == "cartesian_ms") & (surveys["instrument"] == "competence")]
    assert pour.loc["competence.score", "mean"] == pytest.approx(per_participant.groupby("participant")["score"].mean().mean())
    assert competence in set(per_participant.groupby("participant")["score"].mean())


def test_tests_csv_holds_every_test_with_its_method(analysed, export_dir):
    tests = pd.read_csv(analysed / "tests.csv", keep_default_na=False, na_values=[""])
    assert list(tests.columns) == ["task", "cohort", "metric", "test", "group_a", "group_b", "statistic", "p_value", "p_adjusted", "method", "alternative", "note"]
    family = tests[(tests["task"] == "shelf") & (tests["metric"] == "duration_s")]
    assert family["test"].value_counts().to_dict() == {"mann_whitney": 3, "brunner_munzel": 3, "mood_median": 3, "welch_t": 3, "dunn": 3, "kruskal": 1}
    trials = _non_practice(export_dir)
    shelf = trials[trials["task"] == "shelf"]
    dpc, pca = (shelf.loc[shelf["condition"] == c, "duration_s"] for c in ("dpc", "pca"))
    mw = family[(family["test"] == "mann_whitney") & (family["group_a"] == "dpc") & (family["group_b"] == "pca")].iloc[0]
    assert mw["p_value"] == pytest.approx(scipy_stats.mannwhitneyu(dpc, pca).pvalue)
    assert "Holm over 3 pairs" in mw["method"] and mw["alternative"] == "two-sided"
    groups = [shelf.loc[shelf["condition"] == c, "duration_s"] for c in ("cartesian_ms", "dpc", "pca")]
    kw = family[family["test"] == "kruskal"].iloc[0]
    assert kw["p_value"] == pytest.approx(scipy_stats.kruskal(*groups).pvalue) and kw["alternative"] == "omnibus"
    # survey metrics: five participants per group, so Brunner-Munzel is the permutation version
    bm = tests[(tests["metric"] == "competence.score") & (tests["test"] == "brunner_munzel") & tests["p_value"].notna()]
    assert not bm.empty and bm["method"].str.startswith("studentized permutation test").all()
    # every test without a p-value says why
    assert (tests.loc[tests["p_value"].isna(), "note"].fillna("") != "").all()
    # the SPARC twins are tested once, as *_smoothness
    assert "joystick_sparc" not in set(tests["metric"]) and "joystick_smoothness" in set(tests["metric"])


def test_tables_and_report_read_like_the_thesis(analysed):
    b4 = (analysed / "tables" / "b4__shelf__main.md").read_text()
    assert "| Metric | cartesian_ms (1) | dpc (2) | pca (3) |" in b4
    time_row = next(line for line in b4.splitlines() if line.startswith("| Time [s] (Mean ± Std)"))
    assert time_row.count("±") == 4 and "<sup>" in time_row  # the synthetic dpc is much faster
    b3 = (analysed / "tables" / "b3__pour__main.md").read_text()
    for section in ("## Perceived competence", "## Likert questionnaire", "## NASA-TLX", "## Trial metrics"):
        assert section in b3
    assert "| Metric | Group | Mean | Median | StdDev | Min | Max | Q1 | Q3 | Count |" in b3
    tex = (analysed / "tables" / "b4__shelf__main.tex").read_text()
    assert r"\begin{tabular}{lrrr}" in tex and r"cartesian\_ms (1)" in tex and r"$\pm$" in tex and r"\textsuperscript{" in tex
    report = (analysed / "report.md").read_text()
    assert "## Significant results (p_adjusted < 0.05)" in report
    assert "| shelf | main | Time [s] (`duration_s`) |" in report
    for link in ("summary.csv", "tests.csv", "tables/b3__shelf__main.md", "tables/b4__pour__main.tex", "figures/pour__main__outcomes.png"):
        assert f"]({link})" in report
    assert "recomputed from the tick logs for 65 of 65 trials" in report  # 60 test + 5 practice trials


def test_only_the_two_csv_files_and_ddof_zero(export_dir, tmp_path):
    csv_only = tmp_path / "csv_only"
    csv_only.mkdir()
    for name in ("trials.csv", "surveys.csv"):
        shutil.copy(export_dir / name, csv_only / name)
    trials = pd.read_csv(csv_only / "trials.csv")
    trials.loc[0:3, "mode_switches"] = 99  # without ticks the CSV values are used as they stand
    trials.to_csv(csv_only / "trials.csv", index=False)
    out = tmp_path / "out"
    assert main(["analyze", str(csv_only), "--out", str(out), "--ddof", "0", "--no-figures"]) == 0
    assert not (out / "figures").exists()
    summary = pd.read_csv(out / "summary.csv")
    test_trials = trials[~trials["practice"]]
    expected = test_trials.loc[(test_trials["task"] == "shelf") & (test_trials["condition"] == "pca"), "duration_s"].std(ddof=0)
    got = summary[(summary["task"] == "shelf") & (summary["metric"] == "duration_s") & (summary["group"] == "pca")]["std"].iloc[0]
    assert got == pytest.approx(expected)
    first = test_trials.iloc[0]
    switches = summary[(summary["task"] == first["task"]) & (summary["metric"] == "mode_switches") & (summary["group"] == first["condition"])]
    assert switches["max"].iloc[0] == 99
    assert "no tick logs; tick-derived metrics are read from trials.csv as they stand" in (out / "report.md").read_text()


def test_trials_the_server_did_not_simulate_in_real_time_are_named(export_dir, tmp_path):
    copy = tmp_path / "export"
    shutil.copytree(export_dir, copy)
    trials = pd.read_csv(copy / "trials.csv")
    trials["real_time_factor"] = 1.0
    trials.loc[trials.index[:2], "real_time_factor"] = [0.95, 0.97]
    trials.to_csv(copy / "trials.csv", index=False)
    out = tmp_path / "out"
    assert main(["analyze", str(copy), "--out", str(out), "--no-figures"]) == 0
    report = (out / "report.md").read_text()
    first = trials.iloc[0]
    assert f"2 of {len(trials)} live trials ran slower than real time (real_time_factor below 0.99, lowest 0.950)" in report
    assert f"{first['participant']}/{first['task']}/{first['condition']}/{first['trial']}" in report
    # A timing column the analysis does not test as a metric.
    assert "real_time_factor" not in set(pd.read_csv(out / "summary.csv")["metric"])


def test_tick_logs_fill_and_override_the_csv(export_dir, tmp_path):
    copy = tmp_path / "export"
    shutil.copytree(export_dir, copy)
    ticks = pd.read_parquet(copy / "ticks.parquet")  # rewrite the tick logs as a dataset directory
    (copy / "ticks.parquet").unlink()
    (copy / "ticks").mkdir()
    for task, part in ticks.groupby("task"):
        part.to_parquet(copy / "ticks" / f"{task}.parquet", index=False)
    trials = pd.read_csv(copy / "trials.csv")
    trials["joystick_smoothness"] = np.nan  # an exporter that did not compute smoothness
    trials.loc[0, "mode_switches"] = 99
    trials.to_csv(copy / "trials.csv", index=False)
    out = tmp_path / "out"
    assert main(["analyze", str(copy), "--out", str(out), "--no-figures"]) == 0
    summary = pd.read_csv(out / "summary.csv")
    assert summary.loc[summary["metric"] == "joystick_smoothness", "count"].sum() == 60  # 2 tasks x 3 conditions x 10 trials
    assert summary.loc[summary["metric"] == "mode_switches", "max"].max() < 99
    assert "recomputed values differ from trials.csv for mode_switches (1 trials)" in (out / "report.md").read_text()


def test_errors_are_one_line_messages(tmp_path, capsys):
    assert main(["analyze", str(tmp_path / "missing"), "--out", str(tmp_path / "out")]) == 2
    assert "error: export directory" in capsys.readouterr().err
    (tmp_path / "bad").mkdir()
    pd.DataFrame({"participant": ["P01"], "task": ["t"]}).to_csv(tmp_path / "bad" / "trials.csv", index=False)
    assert main(["analyze", str(tmp_path / "bad"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: trials.csv lacks column(s) study, cohort, condition, trial, practice;")
    assert main(["analyze", str(tmp_path / "bad"), "--out", str(tmp_path / "out"), "--alpha", "1.5"]) == 2
    assert "error: invalid analysis option(s): alpha: Input should be less than 1" in capsys.readouterr().err


def test_analyze_help_names_the_options(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["analyze", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for option in ("--out", "--ddof", "--adjust", "--alpha", "--seed", "--no-figures"):
        assert option in out


def test_thesis_conventions_switch(export_dir, tmp_path):
    out = tmp_path / "out"
    assert main(["analyze", str(export_dir), "--out", str(out), "--conventions", "thesis", "--no-figures"]) == 0
    tests = pd.read_csv(out / "tests.csv")
    ran = tests[tests["p_value"].notna()]
    assert len(ran) and (ran["p_adjusted"] == ran["p_value"]).all()
    summary = pd.read_csv(out / "summary.csv")
    trials = _non_practice(export_dir)
    expected = trials.loc[(trials["task"] == "shelf") & (trials["condition"] == "pca"), "duration_s"].std(ddof=0)
    got = summary[(summary["task"] == "shelf") & (summary["metric"] == "duration_s") & (summary["group"] == "pca")]["std"].iloc[0]
    assert got == pytest.approx(expected)
    report = (out / "report.md").read_text()
    assert "`teleop-study analyze --conventions thesis` with ddof = 0, adjust = none" in report
    assert "Brunner-Munzel (t approximation at every sample size, as in the thesis)" in report
