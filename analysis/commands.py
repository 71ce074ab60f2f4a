"""The ``analyze`` subcommand."""

from __future__ import annotations

import argparse
from pathlib import Path

from analysis.options import ADJUST_METHODS, CONVENTIONS


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "analyze",
        help="statistics tables, figures and a report from an export directory",
        description=(
            "Read an export directory (trials.csv, surveys.csv and optionally the tick logs in "
            "ticks.parquet) and write summary.csv, tests.csv, tables in the shapes of the thesis's "
            "Tables B.3 and B.4 (Markdown and LaTeX), figures (PNG and SVG) and report.md to OUT. "
            "Every pair of conditions per task, cohort and metric is compared with Mann-Whitney U, "
            "Brunner-Munzel, Mood's median test and (where Shapiro-Wilk passes) Welch's t-test; three "
            "or more conditions add Kruskal-Wallis and Dunn's test. The comparisons the protocol declares (its "
            "analysis: block, carried by the export as analysis.json) pool conditions across tasks and cohorts "
            "and are written to comparisons.csv."
        ),
    )
    p.add_argument("export_dir", metavar="DIR", type=Path, help="export directory written by `teleop-study export`")
    p.add_argument("--out", required=True, type=Path, help="output directory (created if needed; files are overwritten)")
    p.add_argument("--conventions", choices=tuple(CONVENTIONS), default="default",
                   help="default: sample std, Holm, permutation Brunner-Munzel below 10 observations; thesis: population "
                        "std, no correction, asymptotic Brunner-Munzel (how the thesis computed its figures); "
                        "--ddof and --adjust override the preset")
    p.add_argument("--ddof", type=int, choices=(0, 1), default=None, help="std degrees of freedom: 1 sample std (default), 0 population std as in the thesis")
    p.add_argument("--adjust", choices=ADJUST_METHODS, default=None, help="p-value adjustment over the pairs of a metric (default holm; thesis: none)")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level for marks and the report (default 0.05)")
    p.add_argument("--seed", type=int, default=0, help="seed of Monte Carlo permutation tests (default 0)")
    p.add_argument("--resamples", type=int, default=9999, help="Monte Carlo resamples when a permutation test is too large to enumerate (default 9999)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--plan", type=Path, default=None, metavar="FILE",
                   help="run the comparisons of FILE (a protocol YAML with an analysis: block, or an analysis.json) "
                        "instead of those the export carries")
    p.set_defaults(func=cmd_analyze)


def cmd_analyze(args: argparse.Namespace) -> int:
    from analysis.dataset import read_plan
    from analysis.errors import AnalysisError
    from analysis.options import make_options
    from analysis.pipeline import run_analysis

    options = make_options(
        conventions=args.conventions, ddof=args.ddof, adjust=args.adjust, alpha=args.alpha, seed=args.seed, resamples=args.resamples, figures=not args.no_figures
    )
    plan = None
    if args.plan is not None:
        plan = read_plan(args.plan)
        if plan is None:
            raise AnalysisError(f"{args.plan} declares no comparisons (no analysis: block)")
    result = run_analysis(args.export_dir, args.out, options, plan=plan)
    print(f"wrote {len(result.files)} files to {result.out}")
    print(f"{len(result.tests)} tests, {result.n_significant} significant (p_adjusted < {options.alpha:g})")
    print(f"report: {result.out / 'report.md'}")
    return 0
