"""Display names and the order of metrics in tables, figures and the report.

Survey metrics take their labels, order and table section from the instrument definitions
(:data:`analysis.scoring.REGISTERED`, built from :mod:`server.protocols.instruments`): an item's
``metric_label``, then the instrument's composites, one section per instrument.
"""

from __future__ import annotations

import re

from analysis.scoring import REGISTERED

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
_OUTCOME_LABELS = {"complete": "Complete", "just_missed_pour": "Just Missed Pour", "partial": "Partial", "failed": "Failed"}
_MODE_TIME = re.compile(r"^mode_(\d+)_time_s$")

#: Sections of the B.3-shaped table: (title, metric prefix); "" collects the trial metrics.
SECTIONS: tuple[tuple[str, str], ...] = (
    *((instrument.section, f"{name}.") for name, instrument in REGISTERED.items()),
    ("Trial metrics", ""),
)
SURVEY_PREFIXES = tuple(f"{name}." for name in REGISTERED)


def _words(text: str) -> str:
    return text.replace("_", " ").strip().title()


def metric_label(metric: str) -> str:
    """A readable name: ``duration_s`` -> "Time [s]", ``competence.score`` -> "Perceived Competence"."""
    if metric in _TRIAL_LABELS:
        return _TRIAL_LABELS[metric]
    if m := _MODE_TIME.match(metric):
        return f"Mode {m.group(1)} Time Spent [s]"
    instrument, _, item = metric.partition(".")
    if instrument in REGISTERED:
        return REGISTERED[instrument].labels.get(item, _words(item))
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
    if instrument in REGISTERED:
        order = list(REGISTERED[instrument].labels)  # the items, then the composites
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
