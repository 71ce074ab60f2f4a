"""The survey instruments a protocol can schedule, with their item names, texts and scales.

Item names are what ``surveys.csv`` carries in its ``item`` column and what a survey submission must
answer, every item required:

* ``competence`` (thesis Table B.1), 1-7: ``user_confidence``, ``task_completion``,
  ``robot_navigation``, ``user_autonomy``. Scored as their mean.
* ``likert`` (Table B.2), 1-7: ``accuracy``, ``predictability``, ``recoverability``,
  ``adaptability``, ``control``, ``intuitiveness``, ``reliability``, ``mapping``, ``precision``,
  ``naturalness``.
* ``likert5`` (§4.1.2 and §4.1.3), 1-7: ``intuitive``, ``precise``, ``smoothness``, ``undo``,
  ``control``. The thesis gives only these keywords; the question texts are ours.
* ``nasa_tlx`` 0-100 in steps of 5: ``mental``, ``physical``, ``temporal``, ``performance``,
  ``effort``, ``frustration``. Raw TLX is their mean. When weighted, 15 more items
  ``pair:<a>|<b>`` (every pair of subscales in the order above, a before b) score 0 when the
  participant chose ``a`` as the bigger contributor to workload and 1 when they chose ``b``.

A protocol names ``nasa_tlx_raw`` or ``nasa_tlx_weighted``; both are exported as instrument
``nasa_tlx`` (the weighted one with its pair items).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Literal

from server.errors import TeleopStudyError

#: What a protocol may schedule.
InstrumentName = Literal["competence", "likert", "likert5", "nasa_tlx_raw", "nasa_tlx_weighted"]
#: What the export's ``instrument`` column holds.
ExportInstrument = Literal["competence", "likert", "likert5", "nasa_tlx"]


class SurveyAnswerError(TeleopStudyError, ValueError):
    """A survey submission is incomplete, has unknown items or out-of-range scores."""


@dataclass(frozen=True)
class Item:
    """One question.

    Attributes:
        name: Item name (the ``item`` column of the export).
        text: The question shown to the participant.
        low: Anchor of the lowest score.
        high: Anchor of the highest score.
        label: Short label used in the thesis's tables.
    """

    name: str
    text: str
    low: str
    high: str
    label: str


@dataclass(frozen=True)
class Instrument:
    """A questionnaire: its items and their common scale.

    Attributes:
        name: The protocol's instrument name.
        export_name: The name in ``surveys.csv``.
        title: Heading shown to the participant.
        items: Rated items, in display order.
        minimum: Lowest allowed score.
        maximum: Highest allowed score.
        step: Scores must be ``minimum + k * step``.
        pairs: For weighted NASA-TLX, the 15 subscale pairs ``(a, b)`` to choose between.
    """

    name: InstrumentName
    export_name: ExportInstrument
    title: str
    items: tuple[Item, ...]
    minimum: int
    maximum: int
    step: int
    pairs: tuple[tuple[str, str], ...] = ()

    @property
    def item_names(self) -> list[str]:
        """Every answer name a submission must contain, rated items first, then the pairs."""
        return [item.name for item in self.items] + [pair_item_name(a, b) for a, b in self.pairs]

    def validate_answers(self, answers: dict[str, float]) -> dict[str, float]:
        """Check a complete submission and return it as ``{item: score}`` in display order.

        Rated items must lie in ``[minimum, maximum]`` on the instrument's step; pair items must be
        0 (first subscale chosen) or 1 (second chosen). Every item is required.
        """
        expected = self.item_names
        missing = [name for name in expected if name not in answers]
        unknown = sorted(set(answers) - set(expected))
        if unknown:
            raise SurveyAnswerError(
                f"unknown item(s) {unknown} for instrument {self.name!r}; valid items: {expected}"
            )
        if missing:
            raise SurveyAnswerError(f"missing answer(s) for {missing} of instrument {self.name!r}")
        rated = {item.name for item in self.items}
        clean: dict[str, float] = {}
        for name in expected:
            value = answers[name]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise SurveyAnswerError(f"answer to {name!r} must be a finite number, got {value!r}")
            if name in rated:
                on_step = (value - self.minimum) % self.step == 0
                if not (self.minimum <= value <= self.maximum) or not on_step:
                    raise SurveyAnswerError(
                        f"answer to {name!r} must be one of {self.minimum}..{self.maximum} in steps "
                        f"of {self.step}, got {value!r}"
                    )
            elif value not in (0, 1):
                raise SurveyAnswerError(
                    f"answer to {name!r} must be 0 (first subscale chosen) or 1 (second), got {value!r}"
                )
            clean[name] = float(value)
        return clean


def pair_item_name(first: str, second: str) -> str:
    """The item name of one weighted NASA-TLX pair choice: ``pair:<first>|<second>``."""
    return f"pair:{first}|{second}"


_AGREE = ("Strongly disagree", "Strongly agree")

COMPETENCE = Instrument(
    name="competence",
    export_name="competence",
    title="Perceived competence",
    minimum=1,
    maximum=7,
    step=1,
    items=(
        Item("user_confidence", "I feel confident in my ability to use the teleoperation mapping function.",
             "Not at all true", "Very true", "User Confidence"),
        Item("task_completion", "I am capable of controlling the robot to complete the task.",
             "Not at all true", "Very true", "Task Completion"),
        Item("robot_navigation", "I am able to move the robot to desired locations.",
             "Not at all true", "Very true", "Robot Navigation"),
        Item("user_autonomy", "I am independently able to control the robot.",
             "Not at all true", "Very true", "User Autonomy"),
    ),
)

LIKERT = Instrument(
    name="likert",
    export_name="likert",
    title="Your experience with this interface",
    minimum=1,
    maximum=7,
    step=1,
    items=(
        Item("accuracy", "The robot went where I wanted it to go most of the time.", *_AGREE, "Accuracy"),
        Item("predictability", "I found the robot's behavior was predictable.", *_AGREE, "Predictability"),
        Item("recoverability", "How easy was it to undo mistakes with the system?",
             "Very difficult", "Very easy", "Recoverability"),
        Item("adaptability", "I was able to adapt to the robot's behavior during control.", *_AGREE,
             "Adaptability"),
        Item("control", "How in control of the system did you feel?", "Not at all", "Completely", "Control"),
        Item("intuitiveness", "How intuitive was the robot to control?", "Not at all", "Very", "Intuitiveness"),
        Item("reliability", "How reliable did you find the behavior of the robot while using it?",
             "Not at all", "Very", "Reliability"),
        Item("mapping", "The joystick mapping made controlling the robot easier.", *_AGREE, "Mapping"),
        Item("precision", "How precise were the commands with the teleoperation mapping?",
             "Not at all", "Very", "Precision"),
        Item("naturalness", "How natural did you find controlling the robot?", "Not at all", "Very",
             "Naturalness"),
    ),
)

LIKERT5 = Instrument(
    name="likert5",
    export_name="likert5",
    title="Your experience with this interface",
    minimum=1,
    maximum=7,
    step=1,
    items=(
        Item("intuitive", "How intuitive was the robot to control?", "Not at all", "Very", "Intuitive"),
        Item("precise", "How precise were the commands with this interface?", "Not at all", "Very", "Precise"),
        Item("smoothness", "How smoothly did the robot move?", "Not at all", "Very", "Smoothness"),
        Item("undo", "How easy was it to undo mistakes with the system?", "Very difficult", "Very easy", "Undo"),
        Item("control", "How in control of the system did you feel?", "Not at all", "Completely", "Control"),
    ),
)

_TLX_ITEMS = (
    Item("mental", "Mental demand: how mentally demanding was the task?", "Very low", "Very high", "Mental"),
    Item("physical", "Physical demand: how physically demanding was the task?", "Very low", "Very high",
         "Physical"),
    Item("temporal", "Temporal demand: how hurried or rushed was the pace of the task?", "Very low",
         "Very high", "Temporal"),
    Item("performance", "Performance: how successful were you in accomplishing what you were asked to do?",
         "Perfect", "Failure", "Performance"),
    Item("effort", "Effort: how hard did you have to work to accomplish your level of performance?",
         "Very low", "Very high", "Effort"),
    Item("frustration", "Frustration: how insecure, discouraged, irritated, stressed and annoyed were you?",
         "Very low", "Very high", "Frustration"),
)
TLX_SUBSCALES: tuple[str, ...] = tuple(item.name for item in _TLX_ITEMS)
TLX_PAIRS: tuple[tuple[str, str], ...] = tuple(itertools.combinations(TLX_SUBSCALES, 2))

NASA_TLX_RAW = Instrument(
    name="nasa_tlx_raw", export_name="nasa_tlx", title="Workload (NASA-TLX)",
    minimum=0, maximum=100, step=5, items=_TLX_ITEMS,
)
NASA_TLX_WEIGHTED = Instrument(
    name="nasa_tlx_weighted", export_name="nasa_tlx", title="Workload (NASA-TLX)",
    minimum=0, maximum=100, step=5, items=_TLX_ITEMS, pairs=TLX_PAIRS,
)

INSTRUMENTS: dict[str, Instrument] = {
    instrument.name: instrument
    for instrument in (COMPETENCE, LIKERT, LIKERT5, NASA_TLX_RAW, NASA_TLX_WEIGHTED)
}


def get_instrument(name: str) -> Instrument:
    """The instrument called ``name``; an unknown name lists the known ones."""
    try:
        return INSTRUMENTS[name]
    except KeyError:
        from server.errors import UnknownNameError

        raise UnknownNameError("instrument", name, INSTRUMENTS) from None
