"""Display names and the order of metrics in tables, figures and the report."""

from __future__ import annotations

import re

from analysis.scoring import COMPETENCE_ITEMS, LIKERT5_ITEMS, LIKERT_ITEMS, NASA_TLX_SUBSCALES

_TRIAL_LABELS: dict[str, str] = {
    "duration_s": "Time [s]",
    "mode_switches": "Mode Switches",
    "resets_involuntary": "Resets Involuntary",
    "resets_voluntary": "Resets Voluntary",
    "resets_total": "Resets Total",
    "success": "Success Rate",
    "joystick_smoothness": "Joystick Smoothness (SPARC)",
    "robot_smoothness": "Robot Smoothness (SPARC)",
    "joystick_ldlj": "Joystick Smoothness (LDLJ)",
    "robot_ldlj": "Robot Smoothness (LDLJ)",
    "joystick_sparc": "Joystick SPARC",
    "robot_sparc": "Robot SPARC",
}
_COMPETENCE_LABELS = {
    "user_confidence": "User Confidence",
    "task_completion": "Task Completion",
    "robot_navigation": "Robot Navigation",
    "user_autonomy": "User Autonomy",
    "score": "Perceived Competence",
}
_TLX_LABELS = {
    "mental": "Mental Demand",
    "physical": "Physical Demand",
    "temporal": "Temporal Demand",
    "performance": "Performance",
    "effort": "Effort",
    "frustration": "Frustration",
    "raw": "NASA-TLX (raw)",
    "weighted": "NASA-TLX (weighted)",
}
_OUTCOME_LABELS = {"complete": "Complete", "just_missed_pour": "Just Missed Pour", "partial": "Partial", "failed": "Failed"}
_MODE_TIME = re.compile(r"^mode_(\d+)_time_s$")

#: Sections of the B.3-shaped table: (title, metric prefix); "" collects the trial metrics.
SECTIONS: tuple[tuple[str, str], ...] = (
    ("Perceived competence", "competence."),
    ("Likert questionnaire", "likert."),
    ("Likert questionnaire (5 items)", "likert5."),
    ("NASA-TLX", "nasa_tlx."),
    ("Trial metrics", ""),
)
SURVEY_PREFIXES = ("competence.", "likert.", "likert5.", "nasa_tlx.")


def _words(text: str) -> str:
    return text.replace("_", " ").strip().title()


def metric_label(metric: str) -> str:
    """A readable name: ``duration_s`` -> "Time [s]", ``competence.score`` -> "Perceived Competence"."""
    if metric in _TRIAL_LABELS:
        return _TRIAL_LABELS[metric]
    if m := _MODE_TIME.match(metric):
        return f"Mode {m.group(1)} Time Spent [s]"
    instrument, _, item = metric.partition(".")
    if instrument == "competence":
        return _COMPETENCE_LABELS.get(item, _words(item))
    if instrument == "nasa_tlx":
        return _TLX_LABELS.get(item, _words(item))
    if instrument == "outcome":
        return f"Outcome: {_OUTCOME_LABELS.get(item, _words(item))}"
    return _words(item or metric)


def section_of(metric: str) -> str:
    """The B.3 section title of a metric."""
    for title, prefix in SECTIONS:
        if prefix and metric.startswith(prefix):
            return title
    return SECTIONS[-1][0]


def is_survey_metric(metric: str) -> bool:
    return metric.startswith(SURVEY_PREFIXES)


def metric_sort_key(metric: str) -> tuple:
    """Thesis order: items then composite per instrument; Time, Mode Switches, Resets, mode times,
    Success, smoothness, outcomes for the trial metrics; unknown metrics last, alphabetically."""
    section = [title for title, _ in SECTIONS].index(section_of(metric))
    instrument, _, item = metric.partition(".")
    order: list[str]
    if instrument == "competence":
        order = [*COMPETENCE_ITEMS, "score"]
    elif instrument == "likert":
        order = list(LIKERT_ITEMS)
    elif instrument == "likert5":
        order = list(LIKERT5_ITEMS)
    elif instrument == "nasa_tlx":
        order = [*NASA_TLX_SUBSCALES, "raw", "weighted"]
    else:
        item = metric
        head = ["duration_s", "mode_switches", "resets_involuntary", "resets_voluntary", "resets_total"]
        tail = ["success", "joystick_smoothness", "robot_smoothness", "joystick_ldlj", "robot_ldlj", "joystick_sparc", "robot_sparc"]
        if m := _MODE_TIME.match(metric):
            return (section, len(head), int(m.group(1)), "")
        if metric in head:
            return (section, head.index(metric), 0, "")
        if metric in tail:
            return (section, len(head) + 1 + tail.index(metric), 0, "")
        if metric.startswith("outcome."):
            outcomes = list(_OUTCOME_LABELS)
            name = metric.partition(".")[2]
            return (section, 100, outcomes.index(name) if name in outcomes else len(outcomes), name)
        return (section, 200, 0, metric)
    return (section, order.index(item) if item in order else len(order), 0, item)


def slug(text: str) -> str:
    """A file-name-safe version of a task or cohort name."""
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "-", str(text)).strip("-")
    return cleaned or "none"
