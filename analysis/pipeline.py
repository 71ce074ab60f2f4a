"""``run_analysis``: from an export directory to the tables, figures and report of a paper.

Output layout (``OUT``)::

    summary.csv                     one row per (task, cohort, metric, group)
    tests.csv                       one row per test (per-trial observations; surveys per participant)
    tests_per_participant.csv       one row per test on per-participant values (analysis.participants)
    report.md                       links everything, lists what was significant
    tables/b3__<task>__<cohort>.md|.tex   summary statistics (Table B.3 shape)
    tables/b4__<task>__<cohort>.md|.tex   trial metrics, mean ± std (Table B.4 shape)
    figures/<task>__<cohort>__<kind>.png|.svg
    comparisons.csv                 one row per test of the comparisons the protocol declares
    comparisons_summary.csv         one row per (comparison, metric, group)
    tables/cmp__<comparison>.md|.tex      summary statistics of a comparison (Table B.3 shape)
    figures/cmp__<comparison>__violins.png|.svg

See :mod:`analysis.stats` for the tests and :mod:`analysis.tables` for the marks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from analysis import figures, tables
from analysis.comparisons import COMPARISON_SUMMARY_COLUMNS, COMPARISON_TESTS_COLUMNS, POOLED, run_comparisons
from analysis.design import AnalysisPlan
from analysis.dataset import Export, load_export, observations
from analysis.errors import AnalysisError
from analysis.labels import slug
from analysis.options import AnalysisOptions
from analysis.participants import compare_participants
from analysis.report import write_report
from analysis.stats import compare_conditions, ordered_conditions, significant, summarize


@dataclass
class AnalysisResult:
    """What :func:`run_analysis` produced."""

    out: Path
    summary: pd.DataFrame
    tests: pd.DataFrame
    files: list[Path] = field(default_factory=list)
    n_significant: int = 0


def _families(obs: pd.DataFrame) -> list[tuple[str, str]]:
    pairs = obs[["task", "cohort"]].drop_duplicates()
    return sorted(map(tuple, pairs.to_numpy().tolist()))


def run_analysis(
    export_dir: str | Path, out_dir: str | Path, options: AnalysisOptions | None = None, *, plan: AnalysisPlan | None = None
) -> AnalysisResult:
    """Analyse an export directory and write the outputs to ``out_dir`` (created if needed).

    ``plan`` replaces the comparisons the export carries (:attr:`analysis.dataset.Export.plan`).

    Raises:
        AnalysisError: The export is missing or malformed.
    """
    options = options or AnalysisOptions()
    out = Path(out_dir)
    export: Export = load_export(export_dir)
    obs = observations(export)
    if obs.empty:
        raise AnalysisError(f"{export.directory} holds no non-practice trial and no survey answer to analyse")
    summary = summarize(obs, ddof=options.ddof)
    tests = compare_conditions(obs, options.settings())
    tests_flagged = tests.assign(significant=significant(tests, options.alpha)) if not tests.empty else tests.assign(significant=pd.Series(dtype=bool))

    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    summary.to_csv(out / "summary.csv", index=False)
    tests.to_csv(out / "tests.csv", index=False)
    participant_tests = compare_participants(obs, options.settings())
    participant_tests.to_csv(out / "tests_per_participant.csv", index=False)
    files += [out / "summary.csv", out / "tests.csv", out / "tests_per_participant.csv"]

    sections: list[dict] = []
    for task, cohort in _families(obs):
        family_summary = summary[(summary["task"] == task) & (summary["cohort"] == cohort)]
        family_tests = tests_flagged[(tests_flagged["task"] == task) & (tests_flagged["cohort"] == cohort)]
        family_obs = obs[(obs["task"] == task) & (obs["cohort"] == cohort)]
        conditions = ordered_conditions(family_obs["condition"])
        name = f"{slug(task)}__{slug(cohort)}"
        entry = {"task": task, "cohort": cohort, "conditions": conditions, "tables": [], "figures": []}
        b3_md, b3_tex = tables.render_b3(family_summary, family_tests, task=task, cohort=cohort, alpha=options.alpha, adjust=options.adjust, ddof=options.ddof)
        entry["tables"] += _write(out / "tables" / f"b3__{name}", b3_md, b3_tex, "Summary statistics (Table B.3 shape)")
        b4 = tables.render_b4(family_summary, family_tests, task=task, cohort=cohort, alpha=options.alpha, adjust=options.adjust, ddof=options.ddof)
        if b4 is not None:
            entry["tables"] += _write(out / "tables" / f"b4__{name}", *b4, "Trial metrics, mean ± std (Table B.4 shape)")
        if options.figures:
            title = f"{task} / {cohort}"
            stem = out / "figures" / name
            family_trials = export.trials[(export.trials["task"] == task) & (export.trials["cohort"] == cohort)]
            drawn = [
                ("Violin plots: success, time, NASA-TLX", figures.violins(family_obs, family_tests, conditions, title=title, stem=stem.with_name(f"{name}__violins"))),
                ("Radar: Likert medians", figures.likert_radar(family_obs, family_tests, conditions, instrument="likert", title=f"{title}: Likert medians", stem=stem.with_name(f"{name}__radar_likert"))),
                ("Radar: 5-item Likert medians", figures.likert_radar(family_obs, family_tests, conditions, instrument="likert5", title=f"{title}: 5-item Likert medians", stem=stem.with_name(f"{name}__radar_likert5"))),
                ("Means with 99% confidence intervals", figures.bars_with_ci(family_obs, family_tests, conditions, title=title, stem=stem.with_name(f"{name}__bars_ci99"))),
                ("Subtask outcomes", figures.outcome_breakdown(family_trials, conditions, title=f"{title}: outcomes", stem=stem.with_name(f"{name}__outcomes"))),
            ]
            for caption, paths in drawn:
                if paths:
                    entry["figures"].append((caption, paths))
                    files += paths
        files += [path for _, path in entry["tables"]]
        sections.append(entry)

    if plan is not None:
        export.plan, export.plan_source = plan, "given"
    comparison_entries = _run_comparisons(export, obs, options, out, files) if export.plan is not None else []

    report_path = write_report(
        out, export=export, obs=obs, tests=tests_flagged, sections=sections, options=options, participant_tests=participant_tests,
        comparisons=comparison_entries,
    )
    files.append(report_path)
    n_significant = int(tests_flagged["significant"].sum()) if not tests_flagged.empty else 0
    return AnalysisResult(out=out, summary=summary, tests=tests, files=files, n_significant=n_significant)


def _run_comparisons(export: Export, obs: pd.DataFrame, options: AnalysisOptions, out: Path, files: list[Path]) -> list[dict]:
    """Run the declared comparisons; write comparisons.csv, comparisons_summary.csv, their tables
    and figures; return one report entry per comparison."""
    assert export.plan is not None
    results = run_comparisons(obs, export.plan, options.settings(), ddof=options.ddof)
    all_tests = _concat([r.tests for r in results.values()], COMPARISON_TESTS_COLUMNS)
    all_summary = _concat([r.summary for r in results.values()], COMPARISON_SUMMARY_COLUMNS)
    all_tests.to_csv(out / "comparisons.csv", index=False)
    all_summary.to_csv(out / "comparisons_summary.csv", index=False)
    files += [out / "comparisons.csv", out / "comparisons_summary.csv"]
    entries = []
    for comparison in export.plan.comparisons:
        result = results[comparison.name]
        export.notes.extend(result.notes)
        flagged = result.tests.assign(significant=significant(_as_family(result.tests), options.alpha) if not result.tests.empty else pd.Series(dtype=bool))
        entry = {"comparison": comparison, "tests": flagged, "summary": result.summary, "tables": [], "figures": []}
        if not result.summary.empty:
            family_summary = result.summary.assign(task=comparison.name, cohort=POOLED)
            family_tests = _as_family(flagged)
            name = f"cmp__{slug(comparison.name)}"
            md, tex = tables.render_b3(family_summary, family_tests, task=comparison.title, cohort=POOLED, alpha=options.alpha,
                                       adjust=options.adjust, ddof=options.ddof)
            entry["tables"] += _write(out / "tables" / name, md, tex, "Summary statistics (Table B.3 shape)")
            files += [path for _, path in entry["tables"]]
            if options.figures:
                paths = figures.violins(result.observations, family_tests, list(comparison.groups), title=comparison.title,
                                        stem=out / "figures" / f"{name}__violins")
                if paths:
                    entry["figures"].append(("Violin plots: success, time, NASA-TLX", paths))
                    files += paths
        entries.append(entry)
    return entries


def _concat(frames: list[pd.DataFrame], columns: tuple[str, ...]) -> pd.DataFrame:
    frames = [frame for frame in frames if not frame.empty]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=list(columns))


def _as_family(tests: pd.DataFrame) -> pd.DataFrame:
    """Comparison test rows in the per-family shape (task = comparison, cohort = pooled)."""
    return tests.assign(task=tests["comparison"], cohort=POOLED)


def _write(stem: Path, markdown: str, latex: str, caption: str) -> list[tuple[str, Path]]:
    stem.parent.mkdir(parents=True, exist_ok=True)
    md_path, tex_path = stem.with_suffix(".md"), stem.with_suffix(".tex")
    md_path.write_text(markdown, encoding="utf-8")
    tex_path.write_text(latex, encoding="utf-8")
    return [(caption, md_path), (caption, tex_path)]
