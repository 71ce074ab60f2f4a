"""Tables in the shapes of the thesis's Appendix B, as Markdown and LaTeX.

* **B.3 shape** (summary statistics): one row per metric and condition with Mean, Median, StdDev,
  Min, Max, Q1, Q3 and Count, in sections per instrument (perceived competence, Likert, NASA-TLX,
  trial metrics).
* **B.4 shape** (comparison): one row per trial metric, one column per condition, cells
  "mean ± std".

Significance marks are superscripts naming the test whose ``p_adjusted`` is below alpha (see
:data:`analysis.stat_tests.TEST_MARKS`: W Mann-Whitney U, B Brunner-Munzel, M Mood's median, t Welch t,
D Dunn after a significant Kruskal-Wallis). With two conditions the mark goes on the metric, as in
the thesis; with three or more it goes on each condition and lists the conditions it differs from by
their number, or ``A`` when it differs from all others. The LaTeX uses ``booktabs``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import pandas as pd

from analysis.labels import SECTIONS, is_survey_metric, metric_label, metric_sort_key, section_of
from analysis.stat_tests import TEST_MARKS
from analysis.stats import ADJUST_LABELS, ordered_conditions

#: The tests that mark a table, in the order of their letters: the registered tests with a mark.
MARK_ORDER: tuple[str, ...] = tuple(TEST_MARKS)
STAT_COLUMNS: tuple[tuple[str, str], ...] = (
    ("mean", "Mean"), ("median", "Median"), ("std", "StdDev"), ("min", "Min"), ("max", "Max"),
    ("q1", "Q1"), ("q3", "Q3"), ("count", "Count"),
)


@dataclass(frozen=True)
class Cell:
    """Table cell text plus an optional superscript mark."""

    text: str
    mark: str = ""


@dataclass(frozen=True)
class Table:
    title: str
    header: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]
    align: str  # one of "l" / "r" per column


def _number(value: float, digits: int) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def family_marks(family_tests: pd.DataFrame, conditions: Sequence[str]) -> tuple[str, dict[str, str]]:
    """Marks of one (task, cohort, metric).

    Args:
        family_tests: Its rows of ``tests.csv`` with a boolean ``significant`` column.
        conditions: The conditions in display order (their 1-based position is their number).

    Returns:
        (mark for the metric when there are two conditions, else ""; condition -> mark when there
        are three or more, else empty).
    """
    if family_tests.empty:
        return "", {}
    hits = family_tests[family_tests["significant"] & family_tests["test"].isin(MARK_ORDER)]
    if len(conditions) == 2:
        letters = [TEST_MARKS[test] for test in MARK_ORDER if (hits["test"] == test).any()]
        return ",".join(letters), {}
    number = {condition: i + 1 for i, condition in enumerate(conditions)}
    marks: dict[str, str] = {}
    for condition in conditions:
        others = [c for c in conditions if c != condition]
        by_target: dict[str, str] = {}  # "A" or "2,3" -> test letters, e.g. "WB"
        for test in MARK_ORDER:
            rows = hits[hits["test"] == test]
            against = {b if a == condition else a for a, b in zip(rows["group_a"], rows["group_b"]) if condition in (a, b)}
            if not against:
                continue
            target = "A" if against >= set(others) else ",".join(str(number[c]) for c in others if c in against)
            by_target[target] = by_target.get(target, "") + TEST_MARKS[test]
        if by_target:
            marks[condition] = " ".join(f"{letters}:{target}" for target, letters in by_target.items())
    return "", marks


def _conditions(summary: pd.DataFrame) -> list[str]:
    return ordered_conditions(summary["group"])


def _group_label(condition: str, conditions: Sequence[str]) -> str:
    return condition if len(conditions) <= 2 else f"{condition} ({conditions.index(condition) + 1})"


def legend(*, alpha: float, adjust: str, ddof: int, n_conditions: int) -> str:
    """The caption sentence that explains the marks and the std."""
    std = "sample standard deviation (ddof = 1)" if ddof == 1 else "population standard deviation (ddof = 0)"
    marks = (
        f"Superscripts mark p_adjusted < {alpha:g} ({ADJUST_LABELS[adjust]} over the pairs of a metric): "
        "W Mann-Whitney U, B Brunner-Munzel, M Mood's median test, t Welch's t-test (run only where Shapiro-Wilk "
        "did not reject normality)"
    )
    if n_conditions >= 3:
        marks += (
            ", D Dunn's test after a significant Kruskal-Wallis test; letters before a colon name the tests, "
            "the numbers after it the conditions that differ (A: all other conditions), e.g. WB:3 means Mann-Whitney "
            "and Brunner-Munzel against condition 3"
        )
    return (
        f"{marks}. StdDev is the {std}; success and outcome rates carry the Bernoulli std sqrt(p(1-p)). "
        "Quartiles interpolate linearly."
    )


def _families(
    summary: pd.DataFrame, tests: pd.DataFrame, conditions: list[str], keep: Callable[[str], bool]
) -> list[tuple[str, str, dict[str, str], pd.DataFrame]]:
    """Per metric that ``keep`` accepts, in table order: the metric, its marks (on the metric, and
    per condition) and its summary rows indexed by condition."""
    metrics = sorted({m for m in summary["metric"] if keep(m)}, key=metric_sort_key)
    return [
        (metric, *family_marks(tests[tests["metric"] == metric], conditions), summary[summary["metric"] == metric].set_index("group"))
        for metric in metrics
    ]


def summary_table(summary: pd.DataFrame, tests: pd.DataFrame, section: str) -> Table | None:
    """B.3-shaped table of one section for one (task, cohort)."""
    conditions = _conditions(summary)
    families = _families(summary, tests, conditions, lambda m: section_of(m) == section)
    if not families:
        return None
    rows = []
    for metric, shared, per_condition, metric_rows in families:
        first = True
        for condition in conditions:
            if condition not in metric_rows.index:
                continue
            stats_row = metric_rows.loc[condition]
            cells = [
                Cell(metric_label(metric), shared) if first else Cell(""),
                Cell(_group_label(condition, conditions), per_condition.get(condition, "")),
            ]
            for column, _ in STAT_COLUMNS:
                value = float(stats_row[column])
                cells.append(Cell(str(int(value)) if column == "count" else _number(value, 3)))
            rows.append(tuple(cells))
            first = False
    header = ("Metric", "Group", *(name for _, name in STAT_COLUMNS))
    return Table(section, header, tuple(rows), "ll" + "r" * len(STAT_COLUMNS))


def comparison_table(summary: pd.DataFrame, tests: pd.DataFrame) -> Table | None:
    """B.4-shaped table (trial metrics, "mean ± std" per condition) for one (task, cohort)."""
    conditions = _conditions(summary)
    families = _families(summary, tests, conditions, lambda m: not is_survey_metric(m))
    if not families:
        return None
    rows = []
    for metric, shared, per_condition, metric_rows in families:
        cells = [Cell(f"{metric_label(metric)} (Mean ± Std)", shared)]
        for condition in conditions:
            if condition not in metric_rows.index or int(metric_rows.loc[condition, "count"]) == 0:
                cells.append(Cell("-", per_condition.get(condition, "")))
                continue
            mean, std = float(metric_rows.loc[condition, "mean"]), float(metric_rows.loc[condition, "std"])
            text = f"{_number(mean, 2)} ± {_number(std, 2)}" if math.isfinite(std) else _number(mean, 2)
            cells.append(Cell(text, per_condition.get(condition, "")))
        rows.append(tuple(cells))
    header = ("Metric", *(_group_label(c, conditions) for c in conditions))
    return Table("Trial metrics by condition", header, tuple(rows), "l" + "r" * len(conditions))


# --- rendering -------------------------------------------------------------------------------------

def _md_escape(text: str) -> str:
    return text.replace("|", "\\|")


def _md_cell(cell: Cell) -> str:
    return _md_escape(cell.text) + (f"<sup>{_md_escape(cell.mark)}</sup>" if cell.mark else "")


def to_markdown(table: Table) -> str:
    """A GitHub-flavoured Markdown pipe table."""
    lines = ["| " + " | ".join(_md_escape(h) for h in table.header) + " |"]
    lines.append("|" + "|".join(":---" if a == "l" else "---:" for a in table.align) + "|")
    for row in table.rows:
        lines.append("| " + " | ".join(_md_cell(cell) for cell in row) + " |")
    return "\n".join(lines)


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
    "<": r"$<$", ">": r"$>$",
}


def latex_escape(text: str) -> str:
    """Escape LaTeX's special characters; ``±``, ``<`` and ``>`` become math symbols."""
    escaped = "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)
    return escaped.replace("±", r"$\pm$")


def _tex_cell(cell: Cell) -> str:
    return latex_escape(cell.text) + (rf"\textsuperscript{{{latex_escape(cell.mark)}}}" if cell.mark else "")


def to_latex(table: Table, *, caption: str, label: str) -> str:
    """A ``table`` float with a booktabs ``tabular``."""
    lines = [
        r"\begin{table}[htbp]",
        r"\centering",
        r"\small",
        rf"\caption{{{latex_escape(caption)}}}",
        rf"\label{{{label}}}",
        rf"\begin{{tabular}}{{{table.align}}}",
        r"\toprule",
        " & ".join(latex_escape(h) for h in table.header) + r" \\",
        r"\midrule",
    ]
    previous_metric = None
    for row in table.rows:
        if row[0].text and previous_metric is not None and len(table.header) > 2 and table.header[1] == "Group":
            lines.append(r"\addlinespace")
        previous_metric = row[0].text or previous_metric
        lines.append(" & ".join(_tex_cell(cell) for cell in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines)


def render_b3(summary: pd.DataFrame, tests: pd.DataFrame, *, task: str, cohort: str, alpha: float, adjust: str, ddof: int) -> tuple[str, str]:
    """(Markdown, LaTeX) of the B.3-shaped tables of one (task, cohort)."""
    n_conditions = len(_conditions(summary))
    note = legend(alpha=alpha, adjust=adjust, ddof=ddof, n_conditions=n_conditions)
    md = [f"# Summary statistics: task {task}, cohort {cohort}", ""]
    tex = [f"% Summary statistics (Table B.3 shape): task {task}, cohort {cohort}. Needs \\usepackage{{booktabs}}.", ""]
    for title, _ in SECTIONS:
        table = summary_table(summary, tests, title)
        if table is None:
            continue
        md += [f"## {title}", "", to_markdown(table), "", f"*{note}*", ""]
        caption = f"{title}: summary statistics for task {task}, cohort {cohort}. {note}"
        label = f"tab:b3-{_label_part(task)}-{_label_part(cohort)}-{_label_part(title)}"
        tex += [to_latex(table, caption=caption, label=label), ""]
    return "\n".join(md), "\n".join(tex)


def render_b4(summary: pd.DataFrame, tests: pd.DataFrame, *, task: str, cohort: str, alpha: float, adjust: str, ddof: int) -> tuple[str, str] | None:
    """(Markdown, LaTeX) of the B.4-shaped table of one (task, cohort), or None without trial metrics."""
    table = comparison_table(summary, tests)
    if table is None:
        return None
    note = legend(alpha=alpha, adjust=adjust, ddof=ddof, n_conditions=len(table.header) - 1)
    md = "\n".join([f"# Trial metrics: task {task}, cohort {cohort}", "", to_markdown(table), "", f"*{note}*", ""])
    caption = f"Trial metrics (mean ± std) per condition for task {task}, cohort {cohort}. {note}"
    tex = "\n".join([
        f"% Trial metrics (Table B.4 shape): task {task}, cohort {cohort}. Needs \\usepackage{{booktabs}}.",
        to_latex(table, caption=caption, label=f"tab:b4-{_label_part(task)}-{_label_part(cohort)}"),
        "",
    ])
    return md, tex


def _label_part(text: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in str(text).lower()).strip("-")
