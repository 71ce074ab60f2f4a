"""``report.md``: what was analysed, how, what was significant, and links to every output."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from analysis.labels import metric_label, metric_sort_key
from analysis.stat_tests import TEST_LABELS, TEST_MARKS, stat_tests
from analysis.stats import ADJUST_LABELS, significant


def _p(value: float) -> str:
    if value is None or not math.isfinite(value):
        return ""
    return "< 0.001" if value < 0.001 else f"{value:.3f}"


def _stat(value: float) -> str:
    return "" if value is None or not math.isfinite(value) else f"{value:.3g}"


def _rel(path: Path, out: Path) -> str:
    return path.relative_to(out).as_posix()


def _data_section(export, obs: pd.DataFrame) -> list[str]:
    trials = export.trials
    test_trials = trials[~trials["practice"]]
    lines = [
        "## Data",
        "",
        f"- Export directory: `{export.directory}`",
        f"- {trials['participant'].nunique()} participants, {len(test_trials)} test trials "
        f"({int(trials['practice'].sum())} practice trials excluded), "
        f"{len(export.surveys.values)} scored survey values.",
        "",
        "| Task | Cohort | Condition | Participants | Test trials | Survey responses |",
        "|:---|:---|:---|---:|---:|---:|",
    ]
    surveys = export.surveys.values
    for (task, cohort, condition), rows in obs.groupby(["task", "cohort", "condition"], sort=True):
        n_trials = len(test_trials[(test_trials["task"] == task) & (test_trials["cohort"] == cohort) & (test_trials["condition"] == condition)])
        responses = surveys[(surveys["task"] == task) & (surveys["cohort"] == cohort) & (surveys["condition"] == condition)]
        lines.append(f"| {task} | {cohort} | {condition} | {rows['participant'].nunique()} | {n_trials} | {responses['participant'].nunique()} |")
    notes = export.notes + export.surveys.warnings
    if notes:
        lines += ["", "Notes on the data:", ""] + [f"- {note}" for note in notes]
    return lines + [""]


def _methods_section(options) -> list[str]:
    std = "sample std (ddof = 1)" if options.ddof == 1 else "population std (ddof = 0, as in the thesis's tables)"
    adjust = ADJUST_LABELS[options.adjust]
    return [
        "## Methods",
        "",
        f"- Observations: one value per non-practice trial for trial metrics; one value per participant and condition for survey metrics (`<instrument>.<item>`, plus `competence.score`, `nasa_tlx.raw`, `nasa_tlx.weighted`).",
        f"- Summary statistics: mean, median, {std}, min, max, linear-interpolation quartiles (R type 7), count. Success and outcome rates carry the Bernoulli std sqrt(p(1-p)).",
        "- Every pair of conditions of a (task, cohort, metric): two-sided Mann-Whitney U (exact without ties when a group has at most 8 observations, otherwise normal approximation with tie correction and continuity correction); "
        + (f"two-sided Brunner-Munzel (t approximation, or the studentized permutation test when a group has fewer than {options.permutation_below} observations); "
           if options.permutation_below > 0 else "two-sided Brunner-Munzel (t approximation at every sample size, as in the thesis); ")
        +
        "Mood's median test (chi-square with Yates correction); Welch's t-test where Shapiro-Wilk does not reject normality in either group.",
        "- Three or more conditions: Kruskal-Wallis (tie-corrected), then Dunn's test (scikit-posthocs) on every pair; a Dunn result counts only when Kruskal-Wallis is significant.",
        f"- p_adjusted: {adjust} over the pairs of each test within a (task, cohort, metric); significance means p_adjusted < {options.alpha:g}.",
        f"- Monte Carlo permutation tests use {options.resamples} resamples with seed {options.seed}; the `method` column of tests.csv says which p-values are exact, asymptotic or resampled, and how ties were handled.",
        "- Smoothness: `joystick_smoothness` and `robot_smoothness` are SPARC (spectral arc length) of the joystick deflection speed and the end-effector speed; `*_ldlj` is the log dimensionless jerk of the same profiles.",
        "",
    ]


def _significant_section(tests: pd.DataFrame, options) -> list[str]:
    lines = [f"## Significant results (p_adjusted < {options.alpha:g})", ""]
    hits = tests[tests["significant"]] if not tests.empty else tests
    if hits.empty:
        return lines + ["No test reached significance.", ""]
    lines += [
        "One row per metric with a significant test. Pairs list each significant test by its letter "
        f"({', '.join(f'{mark} {TEST_LABELS[test]}' for test, mark in TEST_MARKS.items())}) with its p_adjusted; "
        "KW is the Kruskal-Wallis p-value. tests.csv has every statistic.",
        "",
        "| Task | Cohort | Metric | KW p | Significant pairs |",
        "|:---|:---|:---|---:|:---|",
    ]
    for (task, cohort, metric), rows in sorted(hits.groupby(["task", "cohort", "metric"]), key=lambda item: (item[0][0], item[0][1], metric_sort_key(item[0][2]))):
        is_omnibus = rows["test"].isin([test.name for test in stat_tests(kind="omnibus")])
        kw = _p(float(rows.loc[is_omnibus, "p_value"].iloc[0])) if is_omnibus.any() else ""
        pairs: dict[tuple[str, str], list[str]] = {}
        for row in rows[~is_omnibus].itertuples(index=False):
            pairs.setdefault((row.group_a, row.group_b), []).append(f"{TEST_MARKS[row.test]} {_p(row.p_adjusted)}")
        text = "; ".join(f"{a} vs {b}: " + ", ".join(found) for (a, b), found in pairs.items())
        lines.append(f"| {task} | {cohort} | {metric_label(metric)} (`{metric}`) | {kw} | {text} |")
    return lines + [""]


_REASONS: tuple[tuple[str, str], ...] = (
    ("all values are equal", "all values are equal"),
    ("below the grand median", "all values at or below the grand median"),
    ("normality rejected", "Shapiro-Wilk rejected normality"),
    ("is constant", "a group is constant (normality cannot be checked)"),
    ("needs at least", "too few observations"),
)


def _reason(note: str) -> str:
    for needle, reason in _REASONS:
        if needle in note:
            return reason
    return note.split(";")[0][:80]


def _untested_section(tests: pd.DataFrame) -> list[str]:
    if tests.empty:
        return []
    empty = tests[tests["p_value"].isna()]
    if empty.empty:
        return []
    reasons = empty["note"].fillna("").map(_reason)
    counts = empty.assign(reason=reasons).groupby(["test", "reason"]).size().reset_index(name="count")
    lines = ["## Tests without a p-value", "", f"{len(empty)} of {len(tests)} tests have no p-value; `note` in tests.csv gives each reason.", "",
             "| Test | Reason | Count |", "|:---|:---|---:|"]
    for row in counts.itertuples(index=False):
        lines.append(f"| {TEST_LABELS[row.test]} | {row.reason.strip()} | {row.count} |")
    return lines + [""]


def _participant_section(tests: pd.DataFrame | None, options) -> list[str]:
    if tests is None or tests.empty:
        return []
    ran = tests[tests["p_value"].notna()]
    ran = ran[significant(ran, options.alpha)]
    lines = [
        f"## Per-participant tests (p_adjusted < {options.alpha:g})",
        "",
        "[tests_per_participant.csv](tests_per_participant.csv): one value per participant and condition "
        "(the mean of the participant's trials: success rate, mean time, mean counts; survey scores as they are), "
        "tested paired where every participant has every condition (Wilcoxon signed-rank; Friedman, then "
        "Conover's post-hoc test) and unpaired otherwise (Mann-Whitney U; Kruskal-Wallis, then Dunn).",
        "",
    ]
    hits = []
    for row in ran.itertuples():
        pair = "all conditions" if row.group_a == "all" else f"{row.group_a} vs {row.group_b}"
        hits.append(f"- {row.task} / {row.cohort} / {row.metric}: {TEST_LABELS[row.test]} ({row.design}, "
                    f"{row.participants} participants), {pair}: p_adjusted {_p(row.p_adjusted)}")
    return lines + (hits or ["None."]) + [""]


def _comparisons_section(entries: list[dict], export, out: Path, options) -> list[str]:
    if not entries:
        return []
    lines = [
        "## Comparisons declared in the protocol",
        "",
        f"From `{export.plan_source}`. Each comparison pools the named conditions across its tasks and cohorts; "
        "[comparisons.csv](comparisons.csv) has every test, [comparisons_summary.csv](comparisons_summary.csv) every group's statistics.",
        "",
    ]
    for entry in entries:
        comparison, tests, summary = entry["comparison"], entry["tests"], entry["summary"]
        included = "; ".join(f"{s.task} ({', '.join(s.cohorts) if s.cohorts else 'every cohort'})" for s in comparison.include)
        groups = "; ".join(f"{g} = {' + '.join(c)}" for g, c in comparison.groups.items())
        lines += [f"### {comparison.title} (`{comparison.name}`)", ""]
        if comparison.reference:
            lines += [f"Reference: {comparison.reference}.", ""]
        lines += [f"- Data: {included}.", f"- Groups: {groups}.", f"- Unit: {comparison.unit}."]
        if not summary.empty:
            sizes = summary.groupby("group", sort=False)["participants"].max()
            lines.append("- Participants per group: " + ", ".join(f"{g} {int(n)}" for g, n in sizes.items()) + ".")
        lines.append("")
        if tests.empty:
            lines += ["No test could be run (see the notes on the data).", ""]
            continue
        lines += ["| Metric | Test | Groups | n (participants / observations) | Statistic | p | p_adjusted | Significant |",
                  "|:---|:---|:---|---:|---:|---:|---:|:---|"]
        for row in sorted(tests.itertuples(index=False), key=lambda r: metric_sort_key(r.metric)):
            pair = "all groups" if row.group_a == "all" else f"{row.group_a} vs {row.group_b}"
            lines.append(f"| {metric_label(row.metric)} | {TEST_LABELS[row.test]} | {pair} | {row.participants} / {row.observations} | "
                         f"{_stat(row.statistic)} | {_p(row.p_value)} | {_p(row.p_adjusted)} | {'yes' if row.significant else ''} |")
        lines.append("")
        for caption, path in entry["tables"]:
            if path.suffix == ".md":
                lines.append(f"- {caption}: [Markdown]({_rel(path, out)}), [LaTeX]({_rel(path.with_suffix('.tex'), out)})")
        for caption, paths in entry["figures"]:
            png = next(p for p in paths if p.suffix == ".png")
            lines += ["", f"![{comparison.title}: {caption}]({_rel(png, out)})"]
        lines.append("")
    return lines


def write_report(
    out: Path, *, export, obs: pd.DataFrame, tests: pd.DataFrame, sections: list[dict], options,
    participant_tests: pd.DataFrame | None = None, comparisons: list[dict] | None = None,
) -> Path:
    """Write ``out/report.md`` and return its path."""
    lines = [
        "# Analysis report",
        "",
        f"Generated by `teleop-study analyze --conventions {options.conventions}` with ddof = {options.ddof}, adjust = {options.adjust}, "
        f"Brunner-Munzel permutation below {options.permutation_below} observations, alpha = {options.alpha:g}, seed = {options.seed}.",
        "",
        "Outputs: [summary.csv](summary.csv) (one row per task, cohort, metric and group), "
        "[tests.csv](tests.csv) (one row per test, with its method, sidedness and notes).",
        "",
    ]
    lines += _comparisons_section(comparisons or [], export, out, options)
    lines += _significant_section(tests, options)
    lines += _participant_section(participant_tests, options)
    lines += _data_section(export, obs)
    for entry in sections:
        lines += [f"## Task {entry['task']}, cohort {entry['cohort']}", "", "Conditions: " + ", ".join(f"{c} ({i + 1})" for i, c in enumerate(entry["conditions"])), ""]
        if len(entry["conditions"]) < 2:
            lines += ["Only one condition, so nothing was compared.", ""]
        for caption, path in entry["tables"]:
            if path.suffix == ".md":
                lines.append(f"- {caption}: [Markdown]({_rel(path, out)}), [LaTeX]({_rel(path.with_suffix('.tex'), out)})")
        lines.append("")
        for caption, paths in entry["figures"]:
            png = next(p for p in paths if p.suffix == ".png")
            svg = next(p for p in paths if p.suffix == ".svg")
            lines += [f"### {caption}", "", f"![{caption}]({_rel(png, out)})", "", f"[SVG]({_rel(svg, out)})", ""]
    lines += _methods_section(options)
    lines += _untested_section(tests)
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
